"""Tunable parameters of the RLPF pallet finder (SI units)."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

from models.errors import RlpfDockError
from rlpf.camera_consensus import ConsensusConfig


class ConfigError(RlpfDockError, ValueError):
    """A finder parameter out of its meaningful range."""


ACCURACY_SIGMAS = 3.0  # promised accuracy (3 cm / 1 deg, issue #11) / the largest predicted
#   sd of an accepted pose (max_sd_*): a Gaussian error beyond 3 sigma is 0.3 % of poses. A
#   pallet that passes every other gate but is less precise is reported as COARSE (a pallet,
#   not a pose to fork from). As-built S300, tuning seeds 0-299: at 2 sigma 84 % accepted with 5
#   poses beyond 3 cm / 1 deg (1.06-1.57 deg at sd 0.39-0.47 deg); at 3 sigma 63 % accepted, 0
#   beyond, and 95 % accepted or coarse either way


@dataclass(frozen=True)
class FinderConfig:
    """Parameters of :class:`rlpf.finder.PalletFinder`.

    The coupling distance of the PCP gate is ``hypot(max(pcp_coupling_sigmas * range_sigma,
    pcp_coupling_min), r * angle_increment)`` at range r, with the scanner's range noise and
    beam spacing: the gate is tied to the sensor.
    """

    laser_height: float = 0.06  # m above the floor: which block sections the laser cuts
    # region of interest in L (m): only points inside are searched
    roi_x: tuple[float, float] = (0.3, 8.0)
    roi_y: tuple[float, float] = (-5.0, 5.0)
    # pixelization
    resolution: float = 0.02  # m per pixel
    # Hough transform of the pixelized scan
    hough_theta_step_deg: float = 1.0  # the fit refines the yaw
    hough_min_votes: int = 5
    hough_max_lines: int = 48  # over all clusters (see lines_per_cluster)
    line_tolerance: float = 0.04  # m: points within this of a line belong to it
    segment_gap: float = 0.06  # m: a gap larger than this along a line splits segments
    min_segments: int = 2  # lines must hold at least this many segments (front blocks)
    # template matching
    template_min_score: float = 0.5  # normalized correlation (see rlpf.template) of a match
    max_candidates_per_line: int = 3
    max_fits: int = 8  # candidates fitted per search pass at most, best template scores first
    # refinement (direct search of the 2D block model)
    fit_coarse_scales: tuple[float, ...] = ()  # m, chamfer stages before the fine direct
    #   search; empty: the template pose is close enough. (0.3, 0.1) for rough initial poses.
    fit_max_evals: int = 30  # direct-search cost evaluations; the Gauss-Newton polish follows
    fit_direct_search: str = "compass"  # or "nelder-mead" (scipy; rlpf.fit.direct_search)
    fit_polish: str = "gauss-newton"  # joint pose-design polish of a family candidate, or
    #   "least-squares" (scipy's trust-region reflective, the peer: rlpf.design)
    pcp_precheck: float = 0.7  # candidates explaining less than this at their template pose
    #   (with twice the coupling distance) are rejected without a fit
    # PCP validation gate
    pcp_accept: float = 0.90
    pcp_ambiguous: float = 0.80
    pcp_coupling_sigmas: float = 3.0
    pcp_coupling_min: float = 0.02  # m
    max_conflicts: int = 1  # real points allowed inside the pockets (free space) of a pallet
    max_conflict_fraction: float = 0.1  # ... or this fraction of its simulated points
    min_depth_points: int = 2  # laser-only acceptance needs this many coupled points behind
    #   the entry face (middle/rear blocks seen through the openings, block sides): the front
    #   face alone is three boxes, which block-like clutter can imitate. 0 = the paper's gate.
    min_simulated_points: int = 6  # a fitted pallet seen by fewer beams is rejected
    # a fit whose predicted 1 sigma (design and block tolerances marginalized) exceeds the
    # accuracy a detection promises (issue #11: none beyond 3 cm / 1 deg accepted) divided by
    # ACCURACY_SIGMAS is rejected as too uncertain
    max_sd_xy: float = 0.03 / ACCURACY_SIGMAS  # m
    max_sd_yaw_deg: float = 1.0 / ACCURACY_SIGMAS  # deg
    max_view_angle_deg: float = 60.0  # a geometric sanity cap: whether an oblique face is
    #   good enough is decided by the predicted accuracy (max_sd_xy, max_sd_yaw_deg)
    # the scan plane is a height band (mounting, pitch and roll on an uneven floor): at range
    # r it lies within laser_height +- (laser_height_tolerance + r sin(laser_tilt_max_deg)),
    # and points on the outline of a board it can reach there are not pocket conflicts
    laser_height_tolerance: float = 0.01  # m
    laser_tilt_max_deg: float = 0.75
    max_board_points: int = 2  # ... but this many of them make a candidate ambiguous (a low
    #   scan plane on a pallet, or boxes deeper than blocks: a 2D scan cannot tell)
    face_overrun_points: int = 1  # points on the face line past its end (rlpf.pcp.face_overrun)
    #   that make an accepted candidate ambiguous (row-shifted fits: 3 cm along the face)
    corridor_length: float = 1.0  # m in front of the entry face that must be free to dock
    corridor_points: int = 2  # real points in the corridor (no mixed pixels) that block it
    design_rounds: int = 2  # design estimate + pose refit rounds for a pallet family
    polish_max_move: float = 0.05  # m: a joint pose-design polish moving more is not kept
    yaw_restarts_deg: tuple[float, ...] = (-2.0, 2.0)  # family fits restarted this far off
    shift_restarts: tuple[float, ...] = (-0.06, 0.06)  # m along the face, likewise
    rival_cost_margin: float = 0.01  # a restart this close in cost (mean per beam) at another
    #   pose is a row-shifted rival: ambiguous
    # local candidate lines: per cluster of points, at most this many lines
    lines_per_cluster: int = 6
    max_pallets: int = 4  # pallets found per scan at most
    alternative_pcp_margin: float = 0.05  # an overlapping, different candidate with a PCP of
    #   at least pcp_accept - this is a rival hypothesis: both ambiguous (see PalletFinder)
    duplicate_distance: float = 0.10  # m: candidates closer than this are one pallet
    duplicate_angle_deg: float = 5.0
    consensus: ConsensusConfig = field(default_factory=ConsensusConfig)  # the camera's gates
    camera_confirms_all: bool = False  # with an image, the camera must also confirm pallets
    #   the laser accepts (the paper asks it only in the PCP 80-90 % band): a 2D section cannot
    #   tell a pallet from boxes laid out like its blocks; costs the pallets the camera rejects

    def __post_init__(self) -> None:
        if self.resolution <= 0 or self.resolution > 0.2:
            raise ConfigError(f"resolution must be in (0, 0.2] m, got {self.resolution}")
        if not 0 < self.pcp_ambiguous <= self.pcp_accept <= 1:
            raise ConfigError("need 0 < pcp_ambiguous <= pcp_accept <= 1")
        if self.fit_polish not in ("gauss-newton", "least-squares"):
            raise ConfigError(f"fit_polish must be 'gauss-newton' or 'least-squares', got "
                              f"{self.fit_polish!r}")
        if self.fit_direct_search not in ("compass", "nelder-mead"):
            raise ConfigError(f"fit_direct_search must be 'compass' or 'nelder-mead', got "
                              f"{self.fit_direct_search!r}")
        if self.roi_x[0] >= self.roi_x[1] or self.roi_y[0] >= self.roi_y[1]:
            raise ConfigError("region of interest: need min < max on each axis")
        if self.min_segments < 1 or self.hough_min_votes < 2:
            raise ConfigError("min_segments >= 1 and hough_min_votes >= 2 are required")

    def replace(self, **kw) -> FinderConfig:
        names = {f.name for f in fields(self)}
        bad = set(kw) - names
        if bad:
            raise ConfigError(f"unknown finder parameter(s): {', '.join(sorted(bad))}")
        return replace(self, **kw)
