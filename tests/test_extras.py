"""A light core: the library and the controller work without any optional extra installed.

The heavy dependencies live in extras (``sim``, ``viz``, ``solvers``, ``bench``, ``devices``); a
subprocess that cannot import any of them still imports qpctrl, loads the robot and runs ticks of
both modes on the default back-end.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# distribution -> (extra, top-level module); typed from the list of extras
OPTIONAL = {
    "mujoco": ("sim", "mujoco"),
    "meshcat": ("viz", "meshcat"),
    "pillow": ("viz", "PIL"),
    "proxsuite": ("solvers", "proxsuite"),
    "osqp": ("solvers", "osqp"),
    "clarabel": ("solvers", "clarabel"),
    "piqp": ("solvers", "piqp"),
    "mink": ("bench", "mink"),
    "pygame": ("devices", "pygame"),
    "pyspacemouse": ("devices", "pyspacemouse"),
    "quadprog": ("quadprog", "quadprog"),
}


def _project() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _dist(req: str) -> str:
    for sep in "<>=!~[ ;":
        req = req.split(sep)[0]
    return req.strip().lower()


def test_heavy_dependencies_are_extras() -> None:
    project = _project()
    core = {_dist(r) for r in project["dependencies"]}
    extras = {name: {_dist(r) for r in reqs} for name, reqs in project["optional-dependencies"].items()}
    for dist, (extra, _) in OPTIONAL.items():
        assert dist not in core, f"{dist} must not be a core dependency"
        assert dist in extras[extra], f"{dist} belongs to the {extra!r} extra"
    assert {"numpy", "pin", "daqp", "qpsolvers", "numba"} <= core
    assert "pdoc" in extras["dev"]


def test_make_test_installs_every_extra_the_tests_need() -> None:
    makefile = (ROOT / "Makefile").read_text()
    line = next(ln for ln in makefile.splitlines() if "pip install" in ln and "-e" in ln)
    installed = line.split("[", 1)[1].split("]", 1)[0].split(",")
    for extra in ("dev", "quadprog", "devices", "sim", "viz", "solvers", "bench"):
        assert extra in installed, f"make test must install the {extra!r} extra: {line.strip()}"


def test_py_typed_ships() -> None:
    assert (ROOT / "qpctrl" / "py.typed").is_file()


_SCRIPT = """
import importlib.abc, importlib.util, sys

BLOCKED = {blocked!r}

class _NotInstalled(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}} (blocked by the test)", name=name)
        return None

_real_find_spec = importlib.util.find_spec
def _find_spec(name, package=None):
    if name.split(".")[0] in BLOCKED:
        return None
    return _real_find_spec(name, package)

sys.meta_path.insert(0, _NotInstalled())
importlib.util.find_spec = _find_spec

import numpy as np
import qpctrl
from qpctrl.description import DUAL_SCENE

robot = qpctrl.load_robot("dual_pa10")
q = np.array(DUAL_SCENE.nominal_q)
ctrl = qpctrl.Controller(robot, solver="daqp", dt=0.01)
for cmd in (qpctrl.Command(qpctrl.Mode.COOPERATIVE, object_twist=[0, 0, 0.01, 0, 0, 0]),
            qpctrl.Command(qpctrl.Mode.REDUNDANCY, redundant_rates=(0.1, -0.1))):
    tick = ctrl.step(q, cmd)
    assert tick.status is qpctrl.Status.OK, tick.describe()
solvers = qpctrl.available_solvers()
assert solvers[0] == "daqp" and not set(solvers) & {{"proxqp", "osqp", "clarabel", "piqp"}}, solvers
loaded = sorted(m for m in BLOCKED if m in sys.modules)
assert not loaded, loaded
print("ok", solvers)
"""


def test_core_works_without_the_extras() -> None:
    blocked = sorted({module for _, module in OPTIONAL.values()})
    script = textwrap.dedent(_SCRIPT.format(blocked=blocked))
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.startswith("ok ['daqp'")
