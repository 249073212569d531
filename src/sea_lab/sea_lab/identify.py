"""`ros2 run sea_lab identify BAGS... --out FILE`: a low-order current -> force ARX model from recorded bags.

API:

- ``load_excitation(bag) -> Excitation``: per tick (LLC sequence, 4 per 10 ms tick) the current that
  reached the motor (``/current_cmd``, what the safety layer let through) and the measured force
  (``/sea/force``), aligned on ``llc_seq``; missing ticks are NaN (a gap splits the data).
- ``fit_arx(data, na, nb) -> Fit``: least squares of F[k] = -sum a_i F[k-i] + sum b_j u[k-j]
  (j >= 1: a command acts over the next period) on the first ``train_fraction`` of every bag; the
  fit is scored on the rest (held out) by free-run simulation: fit % = 100 (1 - |F - F_sim| /
  |F - mean F|) (the usual "fit" of system identification) and the simulation's RMS error [N].
- ``identify(data, orders) -> Fit``: the best held-out fit among the candidate orders whose
  numerator is minimum phase (the DOB inverts it); ties (within 1 point) go to the lower order.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from sea_agent.control.dob import DobError, NominalModel
from sea_data.bags import BagError, find_bag_dirs, read_messages

FORCE_TOPIC = "/sea/force"
COMMAND_TOPIC = "/current_cmd"
SEQ_PER_TICK = 4  # the LLC numbers its datagrams at 400 Hz; the driver publishes every 4th
DEFAULT_ORDERS = ((1, 1), (2, 1), (2, 2), (2, 3), (3, 2), (3, 3), (4, 2), (4, 3))


class IdentifyError(ValueError):
    """Unusable input for identification; the message names the bag or the setting."""


@dataclass(frozen=True)
class Excitation:
    """Aligned per-tick input and output of one bag (NaN where a tick is missing)."""

    name: str
    current_a: np.ndarray
    force_n: np.ndarray


def load_excitation(bag: Path) -> Excitation:
    """The applied current and the measured force of a bag, on a common tick grid."""
    force: dict[int, float] = {}
    current: dict[int, float] = {}
    for topic, _, msg in read_messages(bag, (FORCE_TOPIC, COMMAND_TOPIC)):
        if topic == FORCE_TOPIC:
            force[int(msg.llc_seq)] = float(msg.force_n)
        elif msg.motor_enable:
            current[int(msg.llc_seq)] = float(msg.current_a)
        else:  # the motor was off: no current reached it
            current[int(msg.llc_seq)] = 0.0
    for topic, got in ((FORCE_TOPIC, force), (COMMAND_TOPIC, current)):
        if not got:
            raise IdentifyError(f"bag {bag} has no {topic} messages: identify needs {FORCE_TOPIC} and "
                                f"{COMMAND_TOPIC} (record them, e.g. with the recorder's default topics)")
    seqs = sorted(force)
    first, last = seqs[0], seqs[-1]
    n = (last - first) // SEQ_PER_TICK + 1
    u = np.full(n, np.nan)
    f = np.full(n, np.nan)
    for s, v in force.items():
        if (s - first) % SEQ_PER_TICK == 0:
            f[(s - first) // SEQ_PER_TICK] = v
    for s, v in current.items():
        k = (s - first) // SEQ_PER_TICK
        if 0 <= k < n and (s - first) % SEQ_PER_TICK == 0:
            u[k] = v
    if np.count_nonzero(np.isfinite(u) & np.isfinite(f)) < 50:
        raise IdentifyError(f"bag {bag}: fewer than 50 ticks with both {FORCE_TOPIC} and {COMMAND_TOPIC} "
                            "on the same llc_seq")
    return Excitation(bag.name, u, f)


def _rows(e: Excitation, na: int, nb: int, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
    """Regressors [-F[k-1..k-na], u[k-1..k-nb]] and targets F[k] for k in [lo, hi) with full histories."""
    n0 = max(na, nb)
    ks = np.arange(max(lo, n0), hi)
    if len(ks) == 0:
        return np.zeros((0, na + nb)), np.zeros(0)
    cols = [-e.force_n[ks - i] for i in range(1, na + 1)] + [e.current_a[ks - j] for j in range(1, nb + 1)]
    x = np.stack(cols, axis=1)
    y = e.force_n[ks]
    ok = np.all(np.isfinite(x), axis=1) & np.isfinite(y)
    return x[ok], y[ok]


@dataclass(frozen=True)
class Fit:
    """An identified model and how well it reproduces the held-out data."""

    model: NominalModel
    na: int
    nb: int
    fit_pct: float  # held-out free-run simulation fit [%]
    rmse_n: float  # held-out free-run simulation RMS error [N]
    one_step_rmse_n: float  # held-out one-step-ahead prediction RMS error [N]
    train_ticks: int
    validation_ticks: int

    def as_dict(self) -> dict:
        return {"na": self.na, "nb": self.nb, "validation_fit_pct": round(self.fit_pct, 2),
                "validation_sim_rmse_n": round(self.rmse_n, 3),
                "validation_one_step_rmse_n": round(self.one_step_rmse_n, 3),
                "train_ticks": self.train_ticks, "validation_ticks": self.validation_ticks,
                "dc_gain_n_per_a": round(self.model.dc_gain_n_per_a, 3),
                "poles": [str(complex(round(p.real, 5), round(p.imag, 5))) for p in self.model.poles()],
                "minimum_phase": self.model.minimum_phase}


def _segments(e: Excitation, lo: int, hi: int) -> list[tuple[int, int]]:
    """Contiguous [start, end) runs of ticks with both signals, inside [lo, hi)."""
    ok = np.isfinite(e.current_a) & np.isfinite(e.force_n)
    out, start = [], None
    for k in range(lo, hi):
        if ok[k] and start is None:
            start = k
        elif not ok[k] and start is not None:
            out.append((start, k))
            start = None
    if start is not None:
        out.append((start, hi))
    return out


def fit_arx(data: Sequence[Excitation], na: int, nb: int, train_fraction: float = 0.7) -> Fit:
    """Least-squares ARX(na, nb) on the first train_fraction of every bag, scored on the rest."""
    if na < 0 or nb < 1:
        raise IdentifyError(f"ARX orders: need na >= 0 and nb >= 1, got na={na}, nb={nb}")
    xs, ys = [], []
    for e in data:
        x, y = _rows(e, na, nb, 0, int(len(e.force_n) * train_fraction))
        xs.append(x)
        ys.append(y)
    x, y = np.concatenate(xs), np.concatenate(ys)
    if len(y) < 10 * (na + nb):
        raise IdentifyError(f"only {len(y)} usable ticks to fit ARX({na}, {nb}): record a longer excitation")
    theta, *_ = np.linalg.lstsq(x, y, rcond=None)
    model = NominalModel(tuple(theta[:na]), tuple(theta[na:]))
    sq_err = sq_dev = 0.0
    one_step: list[np.ndarray] = []
    n_val = 0
    for e in data:
        lo = int(len(e.force_n) * train_fraction)
        xv, yv = _rows(e, na, nb, lo, len(e.force_n))
        if len(yv):
            one_step.append(yv - xv @ theta)
        for a, b in _segments(e, lo, len(e.force_n)):
            if b - a <= max(na, nb) + 1:
                continue
            f = e.force_n[a:b]
            sim = model.simulate(e.current_a[a:b], f0=f[:max(na, nb)])
            sq_err += float(np.sum((f - sim) ** 2))
            sq_dev += float(np.sum((f - f.mean()) ** 2))
            n_val += b - a
    if n_val == 0:
        raise IdentifyError("no held-out ticks to score the fit: record a longer excitation")
    fit_pct = 100.0 * (1.0 - math.sqrt(sq_err) / math.sqrt(sq_dev)) if sq_dev > 0 else -math.inf
    osr = float(np.sqrt(np.mean(np.concatenate(one_step) ** 2))) if one_step else math.nan
    return Fit(model, na, nb, fit_pct, math.sqrt(sq_err / n_val), osr, len(y), n_val)


def identify(data: Sequence[Excitation], orders: Sequence[tuple[int, int]] = DEFAULT_ORDERS) -> tuple[Fit, list[Fit]]:
    """The best minimum-phase model over the candidate orders (and every candidate, for the report)."""
    fits = [fit_arx(data, na, nb) for na, nb in orders]
    usable = [f for f in fits if f.model.minimum_phase and math.isfinite(f.fit_pct)]
    if not usable:
        raise IdentifyError("no candidate order gave a minimum-phase numerator: the DOB cannot invert it")
    top = max(f.fit_pct for f in usable)
    best = min((f for f in usable if f.fit_pct >= top - 1.0), key=lambda f: (f.na + f.nb, -f.fit_pct))
    return best, fits


def main(args: list[str] | None = None) -> int:
    argv = sys.argv[1:] if args is None else args
    p = argparse.ArgumentParser(prog="ros2 run sea_lab identify", description=__doc__.splitlines()[0])
    p.add_argument("bags", nargs="+", type=Path, help="bag folders, folders of bags or run folders")
    p.add_argument("--out", type=Path, required=True, help="model file to write (YAML)")
    p.add_argument("--na", type=int, help=f"denominator order (default: choose among {DEFAULT_ORDERS})")
    p.add_argument("--nb", type=int, help="numerator order (with --na)")
    opts = p.parse_args(argv)
    if (opts.na is None) != (opts.nb is None):
        print("identify: error: give --na and --nb together", file=sys.stderr)
        return 2
    try:
        bags = find_bag_dirs(opts.bags)
        if not bags:
            raise IdentifyError(f"no bags under {', '.join(map(str, opts.bags))}")
        data = [load_excitation(b) for b in bags]
        orders = [(opts.na, opts.nb)] if opts.na is not None else DEFAULT_ORDERS
        best, fits = identify(data, orders)
    except (BagError, IdentifyError, DobError) as exc:
        print(f"identify: error: {exc}", file=sys.stderr)
        return 2
    for f in fits:
        print(f"ARX({f.na},{f.nb}): held-out fit {f.fit_pct:.1f} %, sim RMSE {f.rmse_n:.2f} N, one-step RMSE "
              f"{f.one_step_rmse_n:.2f} N, DC gain {f.model.dc_gain_n_per_a:.0f} N/A"
              + ("" if f.model.minimum_phase else " (non-minimum phase)"))
    doc = {"model": best.model.as_dict(), "fit": best.as_dict(), "bags": [str(b) for b in bags],
           "candidates": [f.as_dict() for f in fits]}
    opts.out.parent.mkdir(parents=True, exist_ok=True)
    opts.out.write_text("# Written by `ros2 run sea_lab identify`: nominal current -> force ARX model at 100 Hz\n"
                        + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
    print(f"chose ARX({best.na},{best.nb}): fit {best.fit_pct:.1f} %; wrote {opts.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
