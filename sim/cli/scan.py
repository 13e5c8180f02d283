"""``rlpf-dock scan --scenario NAME [--seed S] [--sensor s300] --out scan.json [--png P]``."""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np

from models.errors import RlpfDockError
from models.files import check_writable, write_atomic
from models.scanner import load_scanner
from rlpf.laserscan import LaserScan, write_scan
from sim.cli import seed_arg
from sim.scenarios import DEFAULT_SCENARIO, build_scenario


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="scenario name ('scenario list')")
    p.add_argument("--seed", type=seed_arg, default=0, help="seed of the scene and of the noise")
    p.add_argument("--sensor", default="s300", help="scanner model (s300, nanoscan3, ust-10lx)")
    p.add_argument("--no-noise", action="store_true", help="exact ranges")
    p.add_argument("--out", required=True, help="scan JSON file to write")
    p.add_argument("--png", help="also draw the scan and the true pallets")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")


def run(args: argparse.Namespace) -> int:
    check_writable(args.out, args.force)
    if args.png:
        check_writable(args.png, args.force)
        if Path(args.png).resolve() == Path(args.out).resolve():
            raise RlpfDockError(f"--png and --out are the same file: {args.out}")
    spec = load_scanner(args.sensor)
    scene = build_scenario(args.scenario, args.seed)
    rng = np.random.default_rng([args.seed, 1])
    ranges, hit = scene.scan(spec, rng, noise=not args.no_noise)
    truth = [{"pallet": p.model_name, **scene.X_LP(i).as_dict()}
             for i, p in enumerate(scene.pallets)]
    scan = LaserScan.from_spec(spec, ranges, frame_id="laser", meta={
        "scenario": scene.name, "seed": args.seed, "sensor": spec.name,
        "ground_truth_X_LP": truth})
    write_scan(scan, args.out, overwrite=args.force)
    c = scan.counts()
    print(f"wrote {args.out}: {spec.name}, {c['beams']} beams, {c['valid']} valid, "
          f"{c['no_return']} no return; {len(truth)} pallet(s) in the scene")
    if args.png:
        from sim.plotting import draw_pallet, new_axes, scan_points

        fig, ax = new_axes(f"{scene.name} (seed {args.seed}), {spec.name}")
        labels = scene.object_labels()
        pts = scan_points(ranges, spec.angles())
        ok_hit = hit[np.isfinite(ranges)]
        is_pallet = np.array([labels[h].startswith("pallet") if h >= 0 else False
                              for h in ok_hit], dtype=bool)
        ax.plot(pts[~is_pallet, 0], pts[~is_pallet, 1], ".", ms=3, color="0.4",
                label="scan: other objects")
        ax.plot(pts[is_pallet, 0], pts[is_pallet, 1], ".", ms=4, color="tab:blue",
                label="scan: pallet")
        for i, p in enumerate(scene.pallets):
            draw_pallet(ax, p.model, scene.X_LP(i), scene.laser_height, "tab:green",
                        "true pallet" if i == 0 else None)
        ax.plot([0], [0], "r^", ms=10, label="laser L")
        ax.legend(loc="upper left", fontsize=8)
        lim = max(6.0, float(np.percentile(np.hypot(*pts.T), 90)) if len(pts) else 6.0)
        ax.set_xlim(-1, lim)
        ax.set_ylim(-lim / 1.5, lim / 1.5)
        save_figure(fig, args.png, args.force)
        print(f"wrote {args.png}")
    return 0


def save_figure(fig, path: str, force: bool) -> None:
    """A matplotlib figure as PNG, written atomically (models.files.write_atomic)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, dpi=110, format="png")
    plt.close(fig)
    write_atomic(path, buf.getvalue(), force)
