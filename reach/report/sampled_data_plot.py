"""``sampled_data.png``: certified P1 and P2 against the largest sampling period H.

One point per stored question (``reach certify RUN --max-period ...``), H = 0 being the ∞ Hz
certified answer; beside them, as separate markers, the exact-period (fixed-frequency) runs given
(``reach run --hz F``, at H = 1/F: a guarantee for that one period only, not for every period
up to it) and, for the paper's TaxiNet network, the paper's fixed-frequency table. Front end
(reads the store, writes the file atomically); nothing here is a soundness step.
"""
from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["PAPER_FIXED_FREQUENCY", "sampled_data_figure", "sampled_data_figure_for_run"]

# the paper's fixed-frequency table (its network, 128 x 128): Hz -> P1 %
PAPER_FIXED_FREQUENCY = {1.0: 90.0, 2.0: 89.0, 10.0: 76.0, 100.0: 0.0}
_DPI = 110


def sampled_data_figure(rows: list[dict], path: str, title: str,
                        exact: dict[float, float] | None = None,
                        paper: dict[float, float] | None = None) -> str:
    """P1 % (left) and P2's last-step cell count (right) against H; ``exact``/``paper`` map a
    frequency [Hz] to a P1 % drawn at H = 1/F."""
    zero = [r for r in rows if r["max_period_s"] + r["delay_s"] == 0]
    delays = sorted({r["delay_s"] for r in rows} | {0.0})
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11.0, 4.2))
    for i, d in enumerate(delays):          # one line per delay, H = 0 (∞ Hz) on the D = 0 one
        line = sorted([r for r in rows if r["delay_s"] == d and r not in zero]
                      + (zero if d == 0 else []), key=lambda r: r["max_period_s"])
        h = [r["max_period_s"] for r in line]
        a1.plot(h, [r["p1"]["safe_percent"] for r in line], "o-", color=f"C{i}",
                label="certified for every gap ≤ H" + (f", delay ≤ {d:g} s" if d else ""))
        a2.plot(h, [r["p2"]["cells_per_step"][-1] for r in line], "o-", color=f"C{i}")
    for marks, style, name in ((exact, "s", "exact period 1/F (ours, one period only)"),
                               (paper, "x", "paper, fixed frequency")):
        if marks:
            pts = sorted((1.0 / f, p) for f, p in marks.items())
            a1.plot([p[0] for p in pts], [p[1] for p in pts], style, color="C3" if style == "s"
                    else "k", label=name, ms=8)
    a1.axhline(50.0, color="0.6", lw=0.8, ls=":")
    a1.set_xscale("symlog", linthresh=0.01)
    a1.set_xlim(left=0.0)
    a1.set_xlabel("largest sampling period H [s] (0 = ∞ Hz)")
    a1.set_ylabel("P1: safe cells [%]")
    a1.set_ylim(-2, 102)
    a1.legend(fontsize=8)
    a2.set_xscale("symlog", linthresh=0.01)
    a2.set_xlim(left=0.0)
    a2.set_xlabel("largest sampling period H [s]")
    a2.set_ylabel("P2: cells at the last step (30 s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=_DPI, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def sampled_data_figure_for_run(run_dir: str, path: str,
                                exact: dict[float, float] | None = None) -> str | None:
    """The figure of a run's stored questions (None when it has none); its certify bounds run,
    a sound 1 Hz baseline, is one exact-period point."""
    from reach.results.summary import run_summary

    s = run_summary(run_dir)
    rows = s.get("sampled_data")
    if not rows:
        return None
    exact = dict(exact or {})
    bounds = os.path.join(run_dir, "bounds-1hz")
    if 1.0 not in exact and os.path.isfile(os.path.join(bounds, "reach.sqlite")):
        exact[1.0] = run_summary(bounds)["p1"]["safe_percent"]
    paper = PAPER_FIXED_FREQUENCY if os.path.basename(str(s.get("network"))) == "AllInOne.onnx" \
        else None
    title = (f"{s['run']}: {s['system']} {'x'.join(map(str, s['grid']))}, "
             f"{os.path.basename(str(s['network']))}")
    return sampled_data_figure(rows, path, title, exact, paper)
