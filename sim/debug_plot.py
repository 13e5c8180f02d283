"""The ``detect --png`` figure: the stages of RLPF on one scan (the paper's Figs. 3-5)."""

from __future__ import annotations

import numpy as np

from rlpf.finder import ACCEPTED, AMBIGUOUS, FindResult, PalletFinder
from rlpf.laserscan import LaserScan
from sim.plotting import draw_pallet, plt, save

COLORS = {ACCEPTED: "tab:green", AMBIGUOUS: "tab:orange"}


def draw_find_result(scan: LaserScan, res: FindResult, finder: PalletFinder, path: str) -> None:
    pts, _ = scan.points()
    fig = plt.figure(figsize=(15, 10))
    # 1: the scan
    ax = fig.add_subplot(2, 3, 1)
    ax.plot(pts[:, 0], pts[:, 1], ".", ms=2, color="0.3")
    ax.plot([0], [0], "r^")
    ax.set_aspect("equal")
    ax.set_title(f"LRF scan: {scan.counts()['valid']} valid of {scan.num_beams} beams")
    # 2: pixelized scan and Hough lines
    grid = res.debug.get("grid")
    ax2 = fig.add_subplot(2, 3, 2)
    if grid is not None:
        h, w = grid.image.shape
        ext = (grid.x0, grid.x0 + w * grid.resolution, grid.y0, grid.y0 + h * grid.resolution)
        ax2.imshow(grid.image > 0, origin="lower", extent=ext, cmap="gray_r",
                   interpolation="nearest")
        for ln in res.debug.get("lines", []):
            p0, p1 = ln.point_at(ln.segments[0][0] - 0.3), ln.point_at(ln.segments[-1][1] + 0.3)
            ax2.plot([p0[0], p1[0]], [p0[1], p1[1]], "-", lw=0.8, alpha=0.7)
        ax2.set_title(f"pixelized ({grid.resolution * 1000:.0f} mm) + Hough lines with >= "
                      f"{finder.config.min_segments} segments: {len(res.debug.get('lines', []))}")
    ax2.set_aspect("equal")
    # 3: rotated templates of the candidates
    ax3 = fig.add_subplot(2, 3, 3)
    tiles = [tpl.image for _, _, tpl in res.debug.get("matches", [])][:8]
    if tiles:
        hmax = max(t.shape[0] for t in tiles)
        row = np.concatenate([np.pad(t, ((0, hmax - t.shape[0]), (2, 2))) for t in tiles], 1)
        ax3.imshow(row > 0, cmap="gray_r", interpolation="nearest", origin="lower")
    ax3.set_title("front-block templates rotated to the candidate lines")
    ax3.set_xticks([])
    ax3.set_yticks([])
    # 4-6: fitted models with their simulated scans, zoomed on each claimed candidate
    shown = [c for c in res.candidates if c.status in (ACCEPTED, AMBIGUOUS)]
    shown += [c for c in res.candidates if c.status not in (ACCEPTED, AMBIGUOUS)
              and c.X_LP is not None]
    for k, c in enumerate(shown[:3]):
        ax = fig.add_subplot(2, 3, 4 + k)
        m = finder._model(c.pallet)
        X = c.X_LP
        ax.plot(pts[:, 0], pts[:, 1], ".", ms=4, color="0.3", label="scan")
        draw_pallet(ax, m, X, finder.config.laser_height, COLORS.get(c.status, "tab:red"),
                    f"fitted {c.pallet}")
        draw_pallet(ax, m, c.X_LP_init, finder.config.laser_height, "tab:purple",
                    "template pose", lw=0.6)
        if c.pcp_result is not None and len(c.pcp_result.simulated_points):
            sp, cp = c.pcp_result.simulated_points, c.pcp_result.coupled
            ax.plot(sp[cp, 0], sp[cp, 1], "o", mfc="none", ms=6, color="tab:blue",
                    label="simulated, coupled")
            ax.plot(sp[~cp, 0], sp[~cp, 1], "x", ms=6, color="tab:red",
                    label="simulated, not coupled")
        cx, cy = X @ np.array([m.length / 2, 0.0])
        r = 0.5 * max(m.length, m.width) + 0.4
        ax.set_xlim(cx - r, cx + r)
        ax.set_ylim(cy - r, cy + r)
        ax.set_aspect("equal")
        ax.set_title(f"{c.status}: PCP {100 * (c.pcp or 0):.0f}%\n{c.reason[:70]}", fontsize=8)
        ax.legend(fontsize=6, loc="lower right")
    fig.suptitle(f"RLPF: {len(res.detections)} pallet(s) accepted, "
                 f"{len(res.candidates)} candidate(s), {res.timing_ms['total']:.1f} ms")
    save(fig, path)


def draw_consensus(image: np.ndarray, camera, res: FindResult, finder: PalletFinder, path: str,
                   points_L: np.ndarray | None = None) -> None:
    """The camera consensus figure (the paper's Figs. 10 and 11) for the candidates that went
    to the camera: per candidate, the image region, the model edge template at the laser
    pose, the extracted (Canny) edges and the chamfer DT; and the full image with the
    camera-LRF points (FOV and occlusion filtered), the laser pose projected (cross) and the
    image match (circle)."""
    from rlpf import camera_consensus as cc

    cam = cc.as_camera(camera)
    asked = [c for c in res.candidates if c.camera is not None and c.X_LP is not None][:3]
    rows = 1 + len(asked)
    fig = plt.figure(figsize=(16, 8 + 3.2 * len(asked)))
    gs = fig.add_gridspec(rows, 4, height_ratios=[2.6] + [1.0] * len(asked))
    ax = fig.add_subplot(gs[0, :])
    ax.imshow(image)
    if points_L is not None and len(points_L):
        pts = cc.camera_lrf_points(cam, points_L)
        hidden = pts.in_fov & ~pts.visible
        ax.plot(pts.uv[pts.visible, 0], pts.uv[pts.visible, 1], ".", ms=3, color="cyan",
                label=f"laser points seen by the camera ({int(pts.visible.sum())})")
        ax.plot(pts.uv[hidden, 0], pts.uv[hidden, 1], "x", ms=4, color="magenta",
                label=f"occluded (sequencing filter, {int(hidden.sum())})")
    for c in asked:
        d = c.camera
        col = COLORS.get(c.status, "tab:red")
        if d.get("laser_uv"):
            ax.plot(*d["laser_uv"], "+", ms=16, mew=2, color=col)
        if d.get("match_uv"):
            ax.plot(*d["match_uv"], "o", ms=14, mfc="none", mew=2, color=col)
            ax.annotate(f"{c.status}: D {d.get('d_chamfer_px')} px, {d.get('distance_px')} px",
                        d["match_uv"], xytext=(8, -14), textcoords="offset points", color=col,
                        fontsize=8, weight="bold")
    ax.set_xlim(0, cam.width)
    ax.set_ylim(cam.height, 0)
    ax.legend(fontsize=7, loc="lower left")
    ax.set_title("camera-LRF image: laser pose projected (+) and chamfer match (o) (Fig. 11)")
    for k, c in enumerate(asked):
        r = cc.consensus(image, cam, finder._model(c.pallet), c.X_LP,
                         finder.config.laser_height, None,
                         finder.config.consensus, keep_images=True)
        if r.roi is None:
            a = fig.add_subplot(gs[1 + k, :])
            a.text(0.5, 0.5, f"{c.pallet}: {r.reason}", ha="center", va="center")
            a.axis("off")
            continue
        u0, v0, w, h = r.roi
        crop = image[v0:v0 + h, u0:u0 + w]
        panels = [(crop, "image region", None),
                  (r.template, "pallet model edges at the laser pose", "gray_r"),
                  (r.edges, f"Canny edges (adaptive {r.canny[0]:.0f}/{r.canny[1]:.0f})",
                   "gray_r"),
                  (r.dt, f"chamfer DT (px, truncated), D = {r.d_chamfer:.2f}", "viridis")]
        for j, (im, title, cmap) in enumerate(panels):
            a = fig.add_subplot(gs[1 + k, j])
            a.imshow(im, cmap=cmap, interpolation="nearest")
            if j == 3:
                du = r.match_uv[0] - r.laser_uv[0]
                dv = r.match_uv[1] - r.laser_uv[1]
                vv, uu = np.nonzero(r.template)
                a.plot(uu + du, vv + dv, ",", color="red")
            a.set_title(f"{c.pallet} {c.status}\n{title}" if j == 0 else title, fontsize=8)
            a.set_xticks([])
            a.set_yticks([])
    fig.suptitle(f"camera consensus: {len(asked)} ambiguous candidate(s); "
                 f"{len(res.detections)} pallet(s) accepted")
    save(fig, path)
