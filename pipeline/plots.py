"""Figure layouts shared by the stages (thesis-style Bode diagrams)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np


def bode_axes(title: str):
    """A figure with magnitude [dB] and phase [deg] axes over frequency [Hz]."""
    fig, (ax_mag, ax_ph) = plt.subplots(2, 1, sharex=True, figsize=(6.4, 5.2))
    ax_mag.set_title(title)
    ax_mag.set_ylabel("magnitude [dB]")
    ax_ph.set_ylabel("phase [deg]")
    ax_ph.set_xlabel("frequency [Hz]")
    ax_mag.set_xscale("log")
    return fig, ax_mag, ax_ph


def bode_curve(ax_mag, ax_ph, f_hz, H, **style) -> None:
    """Draw the complex response `H` at `f_hz`.

    The phase is unwrapped and shifted by whole turns so that it starts in
    (-270, 90] deg, the way Bode diagrams of these plants are usually read.
    """
    phase = np.degrees(np.unwrap(np.angle(H)))
    phase -= 360.0 * np.ceil((phase[0] - 90.0) / 360.0)
    ax_mag.plot(f_hz, 20 * np.log10(np.abs(H)), **style)
    ax_ph.plot(f_hz, phase, **style)


def mark_frequencies(axes, marks: dict[str, float]) -> None:
    """Dashed vertical lines at named frequencies, labelled on the first axis."""
    for i, (label, f) in enumerate(marks.items()):
        for ax in axes:
            ax.axvline(f, color="0.4", ls="--", lw=0.8)
        axes[0].annotate(f"{label} {f:.1f} Hz", xy=(f, 1.0), xycoords=("data", "axes fraction"),
                         xytext=(3, -10 - 10 * i), textcoords="offset points", fontsize=7,
                         color="0.3")


def map_panel(ax, x, y, Z, *, title, xlabel, ylabel, log_x=True, log_y=True, cmap="viridis",
              label=None, stable=None):
    """A filled-contour map of Z over the grid x (rows of Z) by y (columns).

    Where `stable` (a boolean map) is False the panel is hatched grey and the
    stability boundary drawn in red; Z is NaN there.
    """
    X, Y = np.meshgrid(x, y, indexing="ij")
    cs = ax.contourf(X, Y, Z, levels=30, cmap=cmap)
    if stable is not None and not np.all(stable):
        ax.contourf(X, Y, np.where(stable, np.nan, 1.0), levels=[0.5, 1.5], colors="none",
                    hatches=["//"])
        ax.contour(X, Y, np.asarray(stable, dtype=float), levels=[0.5], colors="r",
                   linewidths=1.2)
        ax.plot([], [], color="r", lw=1.2, label="stability boundary")
    ax.set_xscale("log" if log_x else "linear")
    ax.set_yscale("log" if log_y else "linear")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(False)
    cb = ax.figure.colorbar(cs, ax=ax)
    if label:
        cb.set_label(label)
    return cs


def mark_point(ax, x, y, marker, label, color="w"):
    ax.plot([x], [y], marker, color=color, mec="k", ms=8, label=label, ls="none")
