"""Screenshot a robot spec at its nominal grasp in the Meshcat viewer, as in the README.

    python docs/screenshot_robot.py dual_panda docs/robot_dual_panda.png [--camera X Y Z]

Loads the robot (``qpctrl.load_robot``), draws its own visual meshes (the URDF's ``<visual>``
elements, through Pinocchio's MeshcatVisualizer) at the spec's ``nominal_q`` with the scene's
object box, on a loopback-only Meshcat server (``qpctrl.viz.MeshcatServer``), and takes a
headless-Chromium screenshot (``qpctrl.viz.browser.screenshot``), 1024 x 768. Uses qpctrl.viz's
public API only (read-only); the viewer's own scene class draws the PA10's primitives.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import meshcat  # noqa: E402
import meshcat.geometry as mg  # noqa: E402
import meshcat.transformations as mt  # noqa: E402
import pinocchio as pin  # noqa: E402
from pinocchio.visualize import MeshcatVisualizer  # noqa: E402

import qpctrl  # noqa: E402
from qpctrl.viz import MeshcatServer  # noqa: E402
from qpctrl.viz.browser import screenshot  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("robot", help="a spec name or path (dual_pa10, dual_panda, baxter, ...)")
    parser.add_argument("png", type=Path)
    parser.add_argument("--camera", type=float, nargs=3, default=None,
                        help="camera position, world [m] (default: in front, above, to the right)")
    parser.add_argument("--collision", action="store_true",
                        help="draw the collision geometry instead of the visual meshes")
    parser.add_argument("--settle", type=float, default=6.0,
                        help="seconds the page gets to load the meshes before the screenshot "
                             "(a busy machine needs more; default 6)")
    args = parser.parse_args(argv)
    robot = qpctrl.load_robot(args.robot)
    model, _ = robot.full_model()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Pinocchio's note on package_dirs passed twice
        visual = pin.buildGeomFromUrdfString(model, robot.urdf_text, pin.VISUAL, None,
                                             robot.package_dirs)
        collision = pin.buildGeomFromUrdfString(model, robot.urdf_text, pin.COLLISION, None,
                                                robot.package_dirs)
    q = robot.nominal_q if robot.nominal_q is not None else (robot.lower + robot.upper) / 2
    centre = robot.world_T_object[:3, 3] if robot.world_T_object is not None else \
        robot.frame_poses(q, "hand")[:, :3, 3].mean(axis=0)
    camera = np.array(args.camera) if args.camera is not None else centre + [1.1, -0.8, 0.5]
    with MeshcatServer() as server:
        viewer = meshcat.Visualizer(zmq_url=server.zmq_url)
        viz = MeshcatVisualizer(model, collision, collision if args.collision else visual)
        viz.initViewer(viewer=viewer)
        viz.loadViewerModel(rootNodeName=robot.name)
        viz.display(robot.full_configuration(q, model))
        if robot.object_size is not None and robot.world_T_object is not None:
            viewer["object"].set_object(mg.Box(robot.object_size),
                                        mg.MeshLambertMaterial(color=0xD08030, opacity=0.9))
            viewer["object"].set_transform(robot.world_T_object)
        # meshcat's default camera looks at the origin from its own position: move the whole
        # scene so that the object's centre sits at the origin, and place the camera
        viewer.set_transform(mt.translation_matrix(-centre))
        # the camera object sits in meshcat's y-up "rotated" frame: world (x, y, z) -> (x, z, -y)
        x, y, z = camera - centre
        viewer["/Cameras/default/rotated/<object>"].set_property("position", [x, z, -y])
        viewer["/Cameras/default"].set_transform(np.eye(4))
        viewer["/Axes"].set_property("visible", False)
        viewer["/Grid"].set_property("visible", False)
        screenshot(server.web_url, args.png, size=(1024, 768), settle=args.settle)
    print(f"{args.png}: {robot.name} at its nominal grasp, w = {robot.manipulability(q).round(3)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
