"""Figures like the paper's: pose against reference, and pose mismatch, controllers side by side."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tedhr_fmu.rotations import wrap_angle

from .results import atomic_write

_LABELS = ["x [m]", "y [m]", "z [m]", "phi [deg]", "theta [deg]", "psi [deg]"]


def _pose(series):
    ang = np.degrees(np.unwrap(series["euler"], axis=0))
    ang_r = np.degrees(np.unwrap(series["euler_r"], axis=0))
    # put the measured yaw on the same branch as the reference (the paper plots 90..270 deg)
    ang[:, 2] += 360.0 * np.round((ang_r[0, 2] - ang[0, 2]) / 360.0)
    return np.hstack([series["p"], ang]), np.hstack([series["p_r"], ang_r])


def plot_flights(flights: dict[str, dict[str, np.ndarray]], out_dir: Path, title: str = "") -> list[Path]:
    """Write ``pose.png`` (pose and reference) and ``mismatch.png`` (pose minus reference)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    paths = []
    for kind in ("pose", "mismatch"):
        fig, axes = plt.subplots(2, 3, figsize=(15, 7), sharex=True)
        ref_drawn = False
        for name, s in flights.items():
            pose, ref = _pose(s)
            t = s["t"]
            for i, ax in enumerate(axes.flat):
                if kind == "pose":
                    ax.plot(t, pose[:, i], lw=1.0, label=name)
                    if not ref_drawn:
                        ax.plot(t, ref[:, i], "k--", lw=0.8, label="reference")
                else:
                    err = pose[:, i] - ref[:, i]
                    if i >= 3:
                        err = np.degrees(wrap_angle(np.radians(err)))
                    ax.plot(t, err, lw=1.0, label=name)
            ref_drawn = True
        for i, ax in enumerate(axes.flat):
            ax.set_ylabel(_LABELS[i] if kind == "pose" else "error " + _LABELS[i])
            ax.grid(True, alpha=0.3)
            if i >= 3:
                ax.set_xlabel("t [s]")
        axes.flat[0].legend(loc="best", fontsize=8)
        fig.suptitle(f"{title} — {'position and attitude' if kind == 'pose' else 'pose mismatch'}")
        fig.tight_layout()
        path = out_dir / f"{kind}.png"
        atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110), mode="wb")
        plt.close(fig)
        paths.append(path)
    return paths
