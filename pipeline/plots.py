"""Figure layouts shared by the stages (thesis-style Bode diagrams, maps), made for the
book's page: a figure is drawn at the width it is shown at (:data:`PAGE_WIDTH_IN` for a
figure the page shows at 100 %), so that its text keeps the size it was set in."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import ticker

#: The width of a figure shown at 100 % of the book's text column [in].
PAGE_WIDTH_IN = 7.0
#: The smallest font size a figure uses [pt] (9 pt at page width).
MIN_FONT_PT = 9.0


def bode_axes(title: str, width: float = PAGE_WIDTH_IN):
    """A figure with magnitude [dB] and phase [deg] axes over frequency [Hz]."""
    fig, (ax_mag, ax_ph) = plt.subplots(2, 1, sharex=True, figsize=(width, 0.78 * width))
    ax_mag.set_title(title)
    ax_mag.set_ylabel("magnitude [dB]")
    ax_ph.set_ylabel("phase [deg]")
    ax_ph.set_xlabel("frequency [Hz]")
    ax_mag.set_xscale("log")
    ax_ph.yaxis.set_major_locator(ticker.MultipleLocator(90))
    return fig, ax_mag, ax_ph


def wrapped_phase(H) -> np.ndarray:
    """The phase of `H` [deg], unwrapped and then wrapped into (-270, 90] deg, the way
    Bode diagrams of these plants are read: a noisy recording no longer runs off by
    thousands of degrees. NaN where the curve jumps a turn, so no line crosses the plot."""
    phase = np.degrees(np.unwrap(np.angle(H)))
    phase = phase - 360.0 * np.ceil((phase - 90.0) / 360.0)
    jump = np.abs(np.diff(phase)) > 180.0
    out = phase.astype(float)
    out[1:][jump] = np.nan
    return out


def bode_curve(ax_mag, ax_ph, f_hz, H, **style) -> None:
    """Draw the complex response `H` at `f_hz` (phase by :func:`wrapped_phase`)."""
    ax_mag.plot(f_hz, 20 * np.log10(np.abs(H)), **style)
    ax_ph.plot(f_hz, wrapped_phase(H), **style)
    ax_ph.set_ylim(-280, 100)


def mark_frequencies(axes, marks: dict[str, float]) -> None:
    """Dashed vertical lines at named frequencies, labelled at the bottom of the last axis
    (away from the legends, which sit at the top)."""
    for i, (label, f) in enumerate(marks.items()):
        for ax in axes:
            ax.axvline(f, color="0.4", ls="--", lw=0.8)
        axes[-1].annotate(f"{label} {f:.1f} Hz", xy=(f, 0.0), xycoords=("data", "axes fraction"),
                          xytext=(3, 4 + 12 * i), textcoords="offset points", fontsize=MIN_FONT_PT,
                          color="0.2", bbox=dict(fc="w", ec="none", alpha=0.8, pad=0.5))


def _narrow(v) -> bool:
    v = np.asarray(v, dtype=float)
    return np.nanmax(v) / np.nanmin(v) < 20 if np.nanmin(v) > 0 else True


def map_panel(ax, x, y, Z, *, title, xlabel, ylabel, log_x=True, log_y=True, cmap="viridis",
              label=None, stable=None):
    """A filled-contour map of Z over the grid x (rows of Z) by y (columns).

    A log axis that spans less than a factor 20 is drawn linear (a log axis over so
    short a range shows one or two tick labels). Where `stable` (a boolean map) is False
    the panel is hatched grey and the stability boundary drawn in red; Z is NaN there.
    """
    X, Y = np.meshgrid(x, y, indexing="ij")
    cs = ax.contourf(X, Y, Z, levels=30, cmap=cmap)
    if stable is not None and not np.all(stable):
        ax.contourf(X, Y, np.where(stable, np.nan, 1.0), levels=[0.5, 1.5], colors="none",
                    hatches=["//"])
        ax.contour(X, Y, np.asarray(stable, dtype=float), levels=[0.5], colors="r",
                   linewidths=1.2)
        ax.plot([], [], color="r", lw=1.2, label="stability boundary")
    for axis, values, log, setter in ((ax.xaxis, x, log_x, ax.set_xscale),
                                      (ax.yaxis, y, log_y, ax.set_yscale)):
        if log and not _narrow(values):
            setter("log")
        else:
            setter("linear")
            axis.set_major_locator(ticker.MaxNLocator(5))
            fmt = ticker.ScalarFormatter(useMathText=True)
            fmt.set_powerlimits((-2, 3))
            axis.set_major_formatter(fmt)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(False)
    cb = ax.figure.colorbar(cs, ax=ax)
    cb.locator = ticker.MaxNLocator(6)
    cb.update_ticks()
    if label:
        cb.set_label(label)
    return cs


def mark_point(ax, x, y, marker, label, color="w", ms=9):
    """A marker drawn over the axes' edge too (an optimum on the grid's bound stays whole)."""
    ax.plot([x], [y], marker, color=color, mec="k", ms=ms, label=label, ls="none",
            clip_on=False, zorder=5)


def relative_db(rms, rms_none):
    """rms relative to the payload without a TMD [dB]: 20 log10(rms / rms_none). It does
    not depend on the disturbance's amplitude, which the thesis does not state in a way
    its own numbers bear out (the book's Findings: the rms values without a TMD)."""
    return 20.0 * np.log10(np.asarray(rms) / rms_none)


RELATIVE_LABEL = r"rms $\theta_1$ / rms without TMD [dB]"


def plain_log_ticks(axis) -> None:
    """Tick labels of a log axis as plain numbers (0.4, 1, 3), with 2 and 5 between
    decades labelled too, instead of 3×10⁰."""
    axis.set_major_locator(ticker.LogLocator(subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(ticker.FuncFormatter(lambda v, _: f"{v:g}"))
    axis.set_minor_formatter(ticker.NullFormatter())
