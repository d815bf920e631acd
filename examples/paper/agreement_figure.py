"""The figure of docs/results.md, "Agreement under constant imprecision": the normal agents'
diameter (in units of delta) against the round, for CPIH, ``cpih_self`` and ``cpih_memory`` on
the paper's scenario (``cpih-delta-1.toml``: delta = 1, static outlier, 5,000 steps).

    python examples/paper/agreement_figure.py [--rounds N] [--out docs/img/agreement-diameter.png]

Prints one line per rule (final diameter, largest over the second half, safety) as well.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from cpih_net.sim.engine import simulate
from cpih_net.sim.scenario import load_scenario

HERE = Path(__file__).resolve().parent
RULES = (("cpih", ()), ("cpih_self", ()), ("cpih_memory", ()),
         ("cpih_memory", (("rule.gain", 0.25),)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=None)
    parser.add_argument("--scenario", default=str(HERE / "cpih-delta-1.toml"))
    parser.add_argument("--out", default=str(HERE.parent.parent / "docs" / "img"
                                             / "agreement-diameter.png"))
    args = parser.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    for name, extra in RULES:
        overrides = [("rule.name", name), *extra]
        if args.rounds is not None:
            overrides.append(("rounds", args.rounds))
        scenario = load_scenario(args.scenario, overrides)
        result = simulate(scenario)
        delta = scenario.imprecision.size
        history = np.asarray(result.agreement.diameter_history) / delta
        label = name + "".join(f", {k.split('.')[-1]} {v}" for k, v in extra)
        ax.plot(np.arange(history.size), history, label=label, lw=1.2)
        late = history[history.size // 2:]
        print(f"{label:26} final {history[-1]:7.3f} delta  late max {late.max():7.3f} delta  "
              f"safety {'held' if result.safety.held else 'VIOLATED'} "
              f"(max {result.safety.max_violation:.2g})  {result.elapsed:6.1f} s", flush=True)
    ax.axhline(2.0, color="black", lw=0.8, ls="--", label="target 2 delta")
    ax.set_yscale("log")
    ax.set_xscale("symlog", linthresh=10)
    ax.set_xlabel("round")
    ax.set_ylabel("diameter of the normal agents / delta")
    ax.set_title("Paper's scenario (delta = 1, static outlier): agreement")
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
