"""Build the API reference from the docstrings with pdoc: one HTML page per public module.

    python docs/api.py [OUT]          # default out/docs; `make docs` runs this

Every module of the ``qpctrl`` package whose dotted name has no part starting with ``_`` is
documented (the subpackages' ``__all__`` lists the public names, not their submodules, so the
modules are listed here). Docstrings are Google style.
"""

from __future__ import annotations

import os
import pkgutil
import re
import sys
from pathlib import Path

# Sphinx cross-reference roles, which pdoc does not read (it showed ":class:`~x.y`" with its "~"):
# each becomes a code span of the dotted name, which pdoc turns into a link.
_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const|term):`~?([^`<>]+?)`")


def sphinx_roles_to_markdown(text: str) -> str:
    """``:class:`~qpctrl.x.Y``` -> ```qpctrl.x.Y```, for every Sphinx role in a docstring."""
    return _ROLE.sub(lambda m: f"`{m.group(1).strip()}`", text)


def public_modules() -> list[str]:
    """Dotted names of qpctrl and every public submodule, sorted."""
    import qpctrl

    names = ["qpctrl"]
    for info in pkgutil.walk_packages(qpctrl.__path__, "qpctrl."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


def build(out: Path) -> Path:
    """Write the reference to ``out`` and return the path of its index page."""
    # MuJoCo's viewer dependency (glfw) runs a subprocess at import, which pdoc blocks by default.
    os.environ.setdefault("PDOC_ALLOW_EXEC", "1")
    import pdoc
    import pdoc.docstrings
    import pdoc.render

    import qpctrl

    convert = pdoc.docstrings.convert
    if not getattr(convert, "_qpctrl_roles", False):
        def convert_roles(docstring: str, docformat: str, source_file: Path | None) -> str:
            return convert(sphinx_roles_to_markdown(docstring), docformat, source_file)

        convert_roles._qpctrl_roles = True  # type: ignore[attr-defined]
        pdoc.docstrings.convert = convert_roles

    pdoc.render.configure(docformat="google", footer_text=f"qpctrl {qpctrl.__version__}",
                          show_source=True)
    out.mkdir(parents=True, exist_ok=True)
    pdoc.pdoc(*public_modules(), output_directory=out)
    return out / "index.html"


if __name__ == "__main__":
    index = build(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("out/docs"))
    print(f"wrote the API reference: {index}")
