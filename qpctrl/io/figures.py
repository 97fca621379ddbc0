"""The one figure writer: PNG figures of a Sec. V run (the seed paper's Figs. 8-10, the phase
timeline) and of a teleoperation run (``timeline.png``, :func:`write_teleop_figures`).

* ``fig8_redundant_rate.png``: the redundant-axis (S3) rate the operator commanded to each arm,
  with the measured rate;
* ``fig9_internal_force.png``: internal force along x_a, desired and measured, whole run and a
  zoom on interval (i) with the pass band;
* ``fig10_hand_pose.png``: position and orientation departure of both flanges from their pose at
  the start of interval (i) [mm, mrad];
* ``phase_timeline.png``: phases, redundant-joint angles and manipulability.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

__all__ = ["write_teleop_figures", "write_figures", "PHASE_COLOURS", "phase_labels"]

#: One phase vocabulary for every figure: GRASP (the squeeze before the operator starts, which
#: runs in HOLD) and the :class:`~qpctrl.teleop.phases.Phase` names, each with one colour.
PHASE_COLOURS = {"GRASP": "#e4e4e4", "COOPERATIVE": "#cfe8cf", "HOLD": "#f6c6c6",
                 "REDUNDANCY": "#d9d2f0", "PREVIEW": "#fde3b0", "REHEARSAL": "#c9e0f5",
                 "EXECUTION": "#b9ebe6", "SAFE_HOLD": "#ff9c9c"}
_PHASE_COLOURS = PHASE_COLOURS
W_LABEL = "manipulability w [m³]"  # rows in m/s and rad/s: w scales with length³ (docs/theory.md)


def phase_labels(t: np.ndarray, phase: np.ndarray, grasp_end: float) -> np.ndarray:
    """The figures' phase of every tick: GRASP before ``grasp_end`` [s], else the phase name."""
    return np.where(np.asarray(t) < grasp_end - 1e-9, "GRASP",
                    np.char.upper(np.asarray(phase).astype(str)))
_ARM = ("arm 1 (right)", "arm 2 (left)")
_ARM_COLOURS = ("#1f5fa8", "#c0392b")


def _interval(log: dict[str, np.ndarray]) -> tuple[float, float] | None:
    idx = np.flatnonzero(log["phase_slave"] == "REDUNDANCY")
    if idx.size == 0:
        return None
    dt = float(log["dt"])
    return float(log["t"][idx[0]]), float(log["t"][idx[-1]] + dt)


def _shade(ax: Any, span: tuple[float, float] | None, label: bool = True) -> None:
    if span is not None:
        ax.axvspan(*span, color="#b9dcf2", alpha=0.35, lw=0, label="interval (i)" if label else None)


def write_figures(log: dict[str, np.ndarray], out_dir: Path, summary: dict[str, Any],
                  ) -> list[Path]:
    """Write the PNG figures into ``out_dir`` and return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 11, "axes.grid": True, "grid.alpha": 0.3})
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t = log["t"]
    span = _interval(log)
    joint = str(summary.get("redundant_travel", {}).get("joint", "S3"))
    j = log["redundant_index"]
    paths = []

    # Fig. 8 --------------------------------------------------------------------------------
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True, constrained_layout=True)
    for a, ax in enumerate(axes):
        _shade(ax, span)
        ax.plot(t, log["s3_rate_cmd"][:, a], color=_ARM_COLOURS[a], lw=2.2,
                label=f"commanded (master arm {a + 1})")
        ax.plot(t, log["qdot_slave"][:, j[a]], color="k", lw=0.9, ls="--", label="measured (slave)")
        ax.set_ylabel(f"{joint} rate [rad/s]")
        ax.set_title(f"{_ARM[a]}", loc="left", fontsize=11)
        ax.legend(loc="upper left", fontsize=9)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Fig. 8 - {joint} angular velocity commanded from the master arms")
    paths.append(out_dir / "fig8_redundant_rate.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    # Fig. 9 --------------------------------------------------------------------------------
    hr, hd = log["h_r"][:, 0], log["h_r_des"][:, 0]
    checks = {c["name"]: c for c in summary.get("checks", [])}
    band = float(checks.get("internal_force_band", {}).get("limit", 3.0))
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True,
                                   gridspec_kw={"width_ratios": [1.2, 1]})
    _shade(ax0, span)
    ax0.plot(t, hd, color="0.4", lw=2, ls="--", label="desired")
    ax0.plot(t, hr, color=_ARM_COLOURS[0], lw=1.4, label="measured")
    ax0.set_xlabel("time [s]")
    ax0.set_ylabel("internal force along $x_a$ [N]")
    ax0.set_title("whole run (grasp squeeze, then hold)", loc="left", fontsize=11)
    ax0.legend(loc="lower right", fontsize=9)
    if span is not None:
        m = (t >= span[0]) & (t < span[1])
        sp = float(np.median(hd[m]))
        ax1.axhspan(sp - band, sp + band, color="#c8e6c0", alpha=0.5, label=f"pass band +/-{band:g} N")
        ax1.axhspan(sp - 1, sp + 1, color="#8fcf87", alpha=0.5, label="+/-1 N")
        ax1.plot(t[m], hd[m], color="0.4", lw=2, ls="--", label="desired")
        ax1.plot(t[m], hr[m], color=_ARM_COLOURS[0], lw=1.4, label="measured")
        ax1.set_ylim(sp - 1.6 * band, sp + 1.6 * band)
        f = summary.get("internal_force_during_motion", {})
        if f:
            ax1.set_title(f"interval (i): {f['min']:.2f} .. {f['max']:.2f} N", loc="left",
                          fontsize=11)
        ax1.set_xlabel("time [s]")
        ax1.legend(loc="lower right", fontsize=9)
    fig.suptitle("Fig. 9 - internal force in the direction of $x_a$")
    paths.append(out_dir / "fig9_internal_force.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    # Fig. 10 -------------------------------------------------------------------------------
    F = log["flange_slave"]
    i0 = int(np.flatnonzero(t >= span[0])[0]) if span is not None else 0
    dp = (F[:, :, :3, 3] - F[i0][None, :, :3, 3]) * 1e3
    dr = np.array([[pin.log3(F[i0, a, :3, :3].T @ F[k, a, :3, :3]) for a in range(2)]
                   for k in range(len(t))]) * 1e3
    dr = np.einsum("aij,kaj->kai", F[i0, :, :3, :3], dr)  # world axes
    lim_p = float(checks.get("flange_position_drift", {}).get("limit", 1e-3)) * 1e3
    lim_r = float(checks.get("flange_orientation_drift", {}).get("limit", 1e-3)) * 1e3
    fig, axes = plt.subplots(2, 2, figsize=(12, 6.5), sharex=True, constrained_layout=True)
    comp = ("x", "y", "z")
    cc = ("#1b9e77", "#d95f02", "#7570b3")
    sel = slice(i0, None)
    for a in range(2):
        for row, (data, unit, lim) in enumerate(((dp, "mm", lim_p), (dr, "mrad", lim_r))):
            ax = axes[row, a]
            _shade(ax, span, label=False)
            for c in range(3):
                ax.plot(t[sel], data[sel, a, c], color=cc[c], lw=1.3, label=comp[c])
            ax.axhline(lim, color="r", lw=1, ls=":", label=f"limit +/-{lim:g}")
            ax.axhline(-lim, color="r", lw=1, ls=":")
            ax.set_ylim(-1.3 * lim, 1.3 * lim)
            what = "position" if row == 0 else "orientation"
            ax.set_ylabel(f"{what} change [{unit}]")
            ax.set_title(f"{_ARM[a]} flange {what}", loc="left", fontsize=11)
            ax.legend(loc="upper right", fontsize=8, ncol=4)
        axes[1, a].set_xlabel("time [s]")
    fig.suptitle("Fig. 10 - flange pose change from the start of interval (i), world axes")
    paths.append(out_dir / "fig10_hand_pose.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    # phase timeline ------------------------------------------------------------------------
    fig, (ax0, ax1, ax2) = plt.subplots(3, 1, figsize=(10, 6.5), sharex=True, constrained_layout=True,
                                        gridspec_kw={"height_ratios": [0.6, 1.2, 1]})
    grasp_end = float(log["grasp_duration"]) if "grasp_duration" in log else 0.0
    delay = float(log["delay"]) if "delay" in log else 0.0
    for lane, key, end in ((1, "phase", grasp_end), (0, "phase_slave", grasp_end + delay)):
        # the slave runs the grasp's commands one link delay later
        for s in _spans(t, phase_labels(t, log[key], end), float(log["dt"])):
            ax0.barh(lane, s[2] - s[1], left=s[1], color=_PHASE_COLOURS.get(s[0], "#eeeeee"),
                     edgecolor="k", lw=0.5)
            if s[2] - s[1] > 0.04 * (t[-1] - t[0]):
                ax0.text(0.5 * (s[1] + s[2]), lane, s[0], ha="center", va="center", fontsize=9)
    ax0.set_yticks([0, 1], ["slave", "master"])
    ax0.grid(False)
    ax0.set_title("phases", loc="left", fontsize=11)
    for a in range(2):
        ax1.plot(t, log["q_slave"][:, j[a]], color=_ARM_COLOURS[a], lw=1.6, label=f"{_ARM[a]} slave")
        ax1.plot(t, log["q_virtual"][:, j[a]], color=_ARM_COLOURS[a], lw=0.9, ls="--",
                 label=f"{_ARM[a]} virtual")
        ax2.plot(t, log["w_slave"][:, a], color=_ARM_COLOURS[a], lw=1.6, label=_ARM[a])
    ax1.set_ylabel(f"{joint} [rad]")
    ax1.legend(loc="upper right", fontsize=8, ncol=2)
    ax2.set_ylabel(W_LABEL)
    ax2.set_xlabel("time [s]")
    ax2.legend(loc="lower right", fontsize=8)
    fig.suptitle("Phase timeline")
    paths.append(out_dir / "phase_timeline.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def _spans(t: np.ndarray, phase: np.ndarray, dt: float) -> list[tuple[str, float, float]]:
    out: list[list[Any]] = []
    for i, p in enumerate(phase):
        if out and out[-1][0] == p:
            out[-1][2] = float(t[i] + dt)
        else:
            out.append([str(p), float(t[i]), float(t[i] + dt)])
    return [(a, b, c) for a, b, c in out]


def _joint_column(names: list[str], arm: int, short: str) -> int:
    """Column of arm ``arm``'s joint ``short`` (a name with or without the arm's prefix, ``r_S3``,
    ``S3``, ``e0``, ``panda_joint3``) among the 2n joint names; the third joint if not found."""
    for p in ("r_", "l_"):
        short = short.removeprefix(p)
    n_arm = len(names) // 2
    for k, n in enumerate(names[n_arm * arm:n_arm * arm + n_arm]):
        if n == short or n.endswith("_" + short):
            return n_arm * arm + k
    return n_arm * arm + 2  # "auto" or an index: the figure shows the third joint


def write_teleop_figures(L: dict[str, np.ndarray], out: Path, name: str, config: Any) -> list[Path]:
    """The teleoperation figure: ``timeline.png`` (phases, w, the redundant joint, internal force).

    Args:
        L: the run's log; out: the output folder; name: the task's name;
        config: the session's settings (threshold, delay, setpoint, grasp length, joint).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = PHASE_COLOURS
    t, phase = L["t"], L["phase"]
    paths = []
    labels = phase_labels(t, phase, config.grasp_duration)  # the grasp runs in HOLD: shown apart
    names = [str(n) for n in L["joint_names"]]
    if "redundant_joints" in L:  # the joints used at the end (redundant_joint = "auto": chosen)
        j = [int(x) for x in L["redundant_joints"][-1]]
    else:
        j = [_joint_column(names, a, str(config.redundant_joint)) for a in range(2)]
    # the arm whose redundant joint the ghost moved (arm 2 in the PA10 files)
    ghost = L["q_ghost"][:, j]
    travel = [float(np.nanmax(ghost[:, a]) - np.nanmin(ghost[:, a])) if np.isfinite(ghost[:, a]).any()
              else 0.0 for a in range(2)]
    a = 0 if travel[0] > travel[1] else 1

    def shade(ax: Any) -> None:
        start = 0
        for k in range(1, len(t) + 1):
            if k == len(t) or labels[k] != labels[start]:
                ax.axvspan(t[start], t[min(k, len(t) - 1)], color=colours.get(str(labels[start]), "w"),
                           lw=0, zorder=0)
                start = k

    fig, axes = plt.subplots(3, 1, figsize=(11, 8.5), sharex=True)
    ax = axes[0]
    shade(ax)
    ax.plot(t, L["w_virtual"][:, 0], color="tab:blue", label="arm 1 (virtual)")
    ax.plot(t, L["w_virtual"][:, 1], color="tab:red", label="arm 2 (virtual)")
    ax.plot(t, L["w_slave"][:, a], color=("tab:blue", "tab:red")[a], ls=":", label=f"arm {a + 1} (slave)")
    ax.plot(t, L["w_ghost"][:, a], color="tab:orange", lw=2, label=f"arm {a + 1} (ghost)")
    ax.axhline(config.threshold, color="k", ls="--", lw=1, label="threshold")
    ax.set_ylabel(W_LABEL)
    ax.legend(loc="upper right", ncol=5, fontsize=8, framealpha=0.9)
    ax.set_ylim(0.9 * config.threshold, 1.15 * np.nanmax(L["w_virtual"]))
    ax.set_title(f"{name}: phases and manipulability (link delay {config.delay} s)")
    shown = [n for n in ("GRASP", *colours) if (labels == n).any()]
    shown = list(dict.fromkeys(shown))
    handles = [plt.Rectangle((0, 0), 1, 1, color=colours[n]) for n in shown]
    ax.figure.legend(handles, shown, loc="upper center", ncol=len(shown), fontsize=9, frameon=False)
    ax = axes[1]
    shade(ax)
    label = names[j[a]]
    for prefix in ("r_", "l_"):
        label = label.removeprefix(prefix)
    ax.plot(t, np.degrees(L["q_virtual"][:, j[a]]), color="tab:red", label=f"arm {a + 1} {label} (virtual)")
    ax.plot(t, np.degrees(L["q_slave"][:, j[a]]), color="tab:red", ls=":",
            label=f"arm {a + 1} {label} (slave)")
    ax.plot(t, np.degrees(L["q_ghost"][:, j[a]]), color="tab:orange", lw=2,
            label=f"arm {a + 1} {label} (ghost)")
    ax.set_ylabel(f"{label} [deg]")
    ax.legend(loc="lower left", fontsize=8, framealpha=0.9)
    ax = axes[2]
    shade(ax)
    ax.plot(t, L["h_r"][:, 0], color="k", label="internal force along x_a (slave)")
    ax.plot(t, L["h_r_des"][:, 0], color="tab:green", ls="--", label="setpoint")
    ax.set_ylabel("internal force [h_r]_x [N]")
    ax.set_xlabel("time [s]")
    ax.set_ylim(0, 1.3 * config.internal_force[0])
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout(rect=(0, 0, 1, 0.965))
    p = out / "timeline.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    paths.append(p)
    return paths
