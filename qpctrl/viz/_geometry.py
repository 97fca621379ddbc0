"""Meshcat geometry helpers: primitive shapes from the URDF, few-segment cylinders, text images.

The robot is drawn from the same URDF the kinematics load: each ``<visual>`` primitive is attached
to its *carrier*, the nearest link at or above it whose parent joint moves (or the world). Only
carriers get a transform per frame, seven per arm.
"""

from __future__ import annotations

import io
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import meshcat.geometry as mg
import numpy as np

from ..errors import ModelError

# meshcat cylinders are along their y axis, URDF cylinders along z.
_Y_TO_Z = np.array([[1.0, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]])


class Cylinder(mg.Cylinder):
    """meshcat's cylinder with a chosen number of radial segments (meshcat fixes 50)."""

    def __init__(self, height: float, radius: float, segments: int = 32) -> None:
        super().__init__(height, radius)
        self.radialSegments = int(segments)


class Plane(mg.Geometry):
    """A flat rectangle in the xy plane, facing +z (three.js ``PlaneGeometry``)."""

    def __init__(self, width: float, height: float) -> None:
        super().__init__()
        self.width, self.height = float(width), float(height)

    def lower(self, object_data: dict) -> dict:
        return {"uuid": self.uuid, "type": "PlaneGeometry", "width": self.width,
                "height": self.height, "widthSegments": 1, "heightSegments": 1}


@dataclass(frozen=True)
class Visual:
    """One primitive of the robot.

    Attributes:
        link: the URDF link that owns it.
        kind: ``cylinder``, ``box``, ``sphere`` or ``mesh``.
        size: (radius, length) for a cylinder, (x, y, z) for a box, (radius,) for a sphere [m];
            the scale (3,) of a mesh [-].
        carrier_T_visual: (4, 4) the meshcat object's pose in its carrier's frame (for cylinders
            including the y -> z axis swap).
        file: a mesh's file (``.dae``, ``.stl`` or ``.obj``).
    """

    link: str
    kind: str
    size: tuple[float, ...]
    carrier_T_visual: np.ndarray
    file: str = ""

    def geometry(self, segments: int = 32, inflate: float = 1.0) -> mg.Geometry:
        """The meshcat geometry; ``inflate`` scales its cross-section (radius, box sizes; not a
        mesh's, whose scale is in :attr:`transform`)."""
        if self.kind == "mesh":
            loader = {".dae": mg.DaeMeshGeometry, ".stl": mg.StlMeshGeometry,
                      ".obj": mg.ObjMeshGeometry}[Path(self.file).suffix.lower()]
            return loader.from_file(self.file)
        if self.kind == "cylinder":
            return Cylinder(self.size[1], self.size[0] * inflate, segments)
        if self.kind == "box":
            return mg.Box([v * inflate for v in self.size])
        return mg.Sphere(self.size[0] * inflate)


def _origin(el: ET.Element | None) -> np.ndarray:
    T = np.eye(4)
    if el is None:
        return T
    xyz = [float(v) for v in el.get("xyz", "0 0 0").split()]
    r, p, y = (float(v) for v in el.get("rpy", "0 0 0").split())
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), \
        math.sin(y)
    T[:3, :3] = np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                          [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                          [-sp, cp * sr, cp * cr]])
    T[:3, 3] = xyz
    return T


def _mesh_file(filename: str, path: Path, package_dirs: list[str]) -> Path | None:
    """A URDF mesh's file: ``package://`` in ``package_dirs``, else relative to the URDF."""
    if filename.startswith("package://"):
        rel = filename[len("package://"):]
        for root in package_dirs:
            if (Path(root) / rel).is_file():
                return Path(root) / rel
        return None
    p = Path(filename.removeprefix("file://"))
    p = p if p.is_absolute() else path.parent / p
    return p if p.is_file() else None


def _drawn_elements(link: ET.Element, meshes: bool) -> list[ET.Element]:
    """A link's ``<visual>`` elements; drawing a spec robot (``meshes``), its ``<collision>``
    ones, the geometry its simulator uses too (its COLLADA files as fitted boxes: the browser's
    loader misplaces the Baxter's ``.dae`` visuals, whose node transforms it applies)."""
    return link.findall("collision") if meshes else link.findall("visual")


def _fitted_box(file: Path, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre and size (3,) of a mesh's bounding box in its own frame [m] (read by coal)."""
    import coal

    bvh = coal.MeshLoader().load(str(file), scale)
    bvh.computeLocalAABB()
    lo, hi = np.array(bvh.aabb_local.min_), np.array(bvh.aabb_local.max_)
    return 0.5 * (lo + hi), np.maximum(hi - lo, 1e-4)


def read_urdf_visuals(path: Path, text: str | None = None, package_dirs: list[str] | None = None
                      ) -> tuple[list[Visual], dict[str, tuple[str, np.ndarray]]]:
    """The visuals of a URDF, each placed in its carrier's frame.

    Args:
        path: the URDF file (or, with ``text``, where its relative mesh paths start).
        text: the URDF's text (a spec robot's two arms); default read from ``path``.
        package_dirs: where ``package://`` meshes resolve. With it, the ``<collision>``
            geometry is drawn, meshes included (``.stl``, ``.obj``; ``.dae`` as its fitted box);
            without it the ``<visual>`` primitives only.

    Returns:
        (visuals, carrier_of): ``carrier_of[link] = (carrier, carrier_T_link)`` for every link;
        the carrier is ``"world"`` for links welded to the world.

    Raises:
        ModelError: unreadable URDF, a mesh visual without ``package_dirs``, or a mesh file that
            is not there.
    """
    try:
        root = ET.fromstring(text) if text is not None else ET.parse(path).getroot()
    except (OSError, ET.ParseError) as err:
        raise ModelError(f"cannot read robot model file {str(path)!r}: {err}") from err
    parent: dict[str, tuple[str, str, np.ndarray]] = {}
    for joint in root.findall("joint"):  # not a <transmission>'s <joint>
        child_el, parent_el = joint.find("child"), joint.find("parent")
        if child_el is None or parent_el is None:
            raise ModelError(f"robot model {str(path)!r}: joint {joint.get('name')!r} lacks "
                             "a parent or child link")
        parent[child_el.get("link", "")] = (parent_el.get("link", ""), joint.get("type", "fixed"),
                                            _origin(joint.find("origin")))

    carrier_of: dict[str, tuple[str, np.ndarray]] = {}

    def carrier(link: str) -> tuple[str, np.ndarray]:
        if link not in carrier_of:
            if link not in parent:
                carrier_of[link] = ("world", np.eye(4)) if link == "world" else (link, np.eye(4))
            else:
                par, kind, T = parent[link]
                if kind != "fixed":
                    carrier_of[link] = (link, np.eye(4))
                else:
                    c, c_T_par = carrier(par)
                    carrier_of[link] = (c, c_T_par @ T)
        return carrier_of[link]

    visuals = []
    for link in root.findall("link"):
        name = link.get("name", "")
        c, c_T_link = carrier(name)
        for vis in _drawn_elements(link, package_dirs is not None):
            geom = vis.find("geometry")
            shape = geom[0] if geom is not None and len(geom) else None
            T = c_T_link @ _origin(vis.find("origin"))
            if shape is None:
                continue
            if shape.tag == "cylinder":
                size: tuple[float, ...] = (float(shape.get("radius", 0)),
                                           float(shape.get("length", 0)))
                visuals.append(Visual(name, "cylinder", size, T @ _Y_TO_Z))
            elif shape.tag == "box":
                size = tuple(float(v) for v in shape.get("size", "0 0 0").split())
                visuals.append(Visual(name, "box", size, T))
            elif shape.tag == "sphere":
                visuals.append(Visual(name, "sphere", (float(shape.get("radius", 0)),), T))
            elif shape.tag == "mesh" and package_dirs is not None:
                file = _mesh_file(shape.get("filename", ""), path, package_dirs)
                if file is None or file.suffix.lower() not in (".dae", ".stl", ".obj"):
                    raise ModelError(f"robot model {str(path)!r}: link {name!r}: mesh "
                                     f"{shape.get('filename')!r} not found or not .dae/.stl/.obj")
                scale = tuple(float(v) for v in shape.get("scale", "1 1 1").split())
                if file.suffix.lower() == ".dae":
                    centre, extent = _fitted_box(file, np.array(scale))
                    B = np.eye(4)
                    B[:3, 3] = centre
                    visuals.append(Visual(name, "box", tuple(float(v) for v in extent), T @ B))
                else:
                    visuals.append(Visual(name, "mesh", scale, T @ np.diag([*scale, 1.0]), str(file)))
            else:
                raise ModelError(f"robot model {str(path)!r}: link {name!r} has a "
                                 f"{shape.tag!r} visual; qpctrl.viz draws primitives only")
    for name in parent:
        carrier(name)
    return visuals, carrier_of


def text_png(lines: list[tuple[str, int]], background: tuple[float, float, float, float],
             size: tuple[int, int] = (1024, 256), foreground=(255, 255, 255, 255)) -> bytes:
    """A PNG with centred lines of text on a rounded rectangle.

    Args:
        lines: (text, font size [px]) from top to bottom.
        background: RGBA in [0, 1].
        size: image (width, height) [px].
    """
    from PIL import Image, ImageDraw

    img = Image.new("RGBA", size, (0, 0, 0, 0))
    draw = ImageDraw.Draw(img)
    fill = tuple(int(round(255 * c)) for c in background)
    draw.rounded_rectangle((2, 2, size[0] - 3, size[1] - 3), radius=size[1] // 6, fill=fill)
    fonts = [_font(px) for _, px in lines]
    heights = [f.getbbox(t)[3] - f.getbbox(t)[1] for (t, _), f in zip(lines, fonts, strict=True)]
    gap = size[1] * 0.08
    y = (size[1] - sum(heights) - gap * (len(lines) - 1)) / 2
    for (text, _), font, h in zip(lines, fonts, heights, strict=True):
        box = font.getbbox(text)
        draw.text(((size[0] - (box[2] - box[0])) / 2 - box[0], y - box[1]), text, font=font,
                  fill=foreground)
        y += h + gap
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def _font(px: int):
    from PIL import ImageFont

    try:
        import matplotlib

        ttf = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans-Bold.ttf"
        return ImageFont.truetype(str(ttf), px)
    except (ImportError, OSError):
        return ImageFont.load_default(px)


def textured_plane(png: bytes, width: float, height: float, **material) -> mg.Mesh:
    """A plane of ``width`` x ``height`` [m] showing ``png`` (transparent where the PNG is)."""
    texture = mg.ImageTexture(mg.PngImage(png))
    mat = mg.MeshBasicMaterial(map=texture, transparent=True, **material)
    return mg.Mesh(Plane(width, height), mat)


def line_segments(points: np.ndarray, color: int, opacity: float = 1.0) -> mg.LineSegments:
    """Line segments between consecutive point pairs, ``points`` (2k, 3) [m]."""
    pts = np.asarray(points, dtype=np.float32).T
    mat = mg.LineBasicMaterial(color=color, opacity=opacity, transparent=opacity < 1.0)
    return mg.LineSegments(mg.PointsGeometry(position=pts), mat)


def rgb_int(rgb: tuple[float, float, float]) -> int:
    """(r, g, b) in [0, 1] -> 0xRRGGBB."""
    r, g, b = (int(round(255 * min(max(c, 0.0), 1.0))) for c in rgb)
    return (r << 16) | (g << 8) | b
