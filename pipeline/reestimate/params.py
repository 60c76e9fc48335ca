"""Constants, parameters and the error of the re-estimation (``pipeline.reestimate``).

Epoch kinds (``EPOCH_*``, named in the states table's ``epoch_kind``), event kinds
(``KIND_*``, named in impacts_reestimated's ``kind``), microphone sources (``SOURCE_*``),
``EstimateConfig`` (physics of the rig and tuning, units in the names, validated by its
``RANGES`` table) and
``EstimateError``.
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar

from ..configcheck import Range, at_least, check, positive
from ..errors import DppError


EPOCH_FLIGHT, EPOCH_CONTACT, EPOCH_NONE = 0, 1, -1


EPOCH_KIND_NAMES = {EPOCH_FLIGHT: "flight", EPOCH_CONTACT: "contact", EPOCH_NONE: "none"}


KIND_IMPACT, KIND_CONTACT_BEGINS, KIND_CONTACT_ENDS, KIND_BREAK, KIND_HOP = range(5)


KIND_NAMES = ("impact", "contact_begins", "contact_ends", "break", "hop")


SOURCE_MIC_CONFIRMED, SOURCE_TRACK_FOUND, SOURCE_MIC_REJECTED = "mic_confirmed", "track_found", "mic_rejected"


class EstimateError(DppError):
    """An episode cannot be re-estimated: no detections, no calibration, bad inputs."""


@dataclasses.dataclass(frozen=True)
class EstimateConfig:
    """Physical constants and tuning of the re-estimation (units in the names).

    Physics and blade geometry must be those of the rig (``from_config`` takes them from
    a ``pipeline.params.SimConfig``); ``restitution`` is the prior of the impact law's
    restitution, which each episode estimates from its own impacts
    (``pipeline.reestimate.restitution``; a run's first episode: later ones start from the
    run's pooled estimate), ``restitution_sigma`` how well the configured
    value is known (the estimate's prior standard deviation: a tiny value trusts the
    configuration alone). Tuning: ``threshold_dn``/``min_pixels`` of the
    whole-frame search; ``sigma_px`` the centroid noise per image axis; ``max_reproj_px``
    the largest stereo reprojection error of a usable pair; ``gate_chi2`` the squared
    Mahalanobis distance (3 dof) beyond which a point is off a fit; ``tukey_c`` the
    biweight constant (in Mahalanobis units) of the robust refit; ``min_flight_frames``
    the fewest frames of a resolvable flight; ``contact_gap_sigmas`` how many standard
    deviations of the normal measurement noise (plus ``contact_gap_margin_m``) a point
    may be off the blade surface and still be on it; ``blade_margin_m`` how far outside
    the blade rectangle an impact point may fall (fit error); ``mic_gate_m`` how far
    from the blade the fitted ball may be at a microphone event that is tested as an
    impact; ``mic_match_s`` how close a microphone event must be to an impact of the
    track to confirm it; ``mic_sigma_s`` the microphone's timing noise;
    ``contact_window_s`` the half window of the contact smoother; ``rolling_factor`` the
    rolling acceleration over gravity along the blade (5/7, a solid ball);
    ``knot_sigma_m`` how far from the blade surface the ball may be at an impact (and the
    continuity tolerance of the joint fits); ``hop_evidence_chi2`` how much better (in
    chi^2 of the frames' distances from the blade) the alternative must fit to drop a
    heard hop or to end the hops; ``liftoff_margin_mps2`` how far below zero the normal
    specific force of the blade under a resting ball must fall to lift it off
    (``liftoff``); ``edge_extrapolate_s`` how far the first and last
    epochs extend beyond their first and last usable frame (to frames seen by one camera
    only); ``support_measured_s`` / ``support_bridge_s`` how far from a used measurement a
    state is still measured / bridged (``pipeline.support``); ``law_alpha_sigma`` and
    ``law_floor_mps`` the uncertainty of the impact law in the joint fits (``chains``): the
    restitution's (times the normal speed, along the normal) and a floor on every component
    [m/s]; ``law_alpha_sigma`` 0 leaves the law out; ``law_move_sigmas``: the law is left
    out again at an event whose time it moves by more than this many sigmas of the fit
    without it (0: never); never applied at an event without a microphone event.
    """

    gravity_mps2: float = 9.81
    ball_radius_m: float = 0.02
    restitution: float = 0.7
    restitution_sigma: float = 0.1
    rolling_factor: float = 5.0 / 7.0
    blade_s_min_m: float = 0.35
    blade_s_max_m: float = 1.0
    blade_half_width_m: float = 0.1
    threshold_dn: float = 40.0
    min_pixels: int = 3
    sigma_px: float = 0.5
    max_reproj_px: float = 4.0
    gate_chi2: float = 16.0
    tukey_c: float = 4.685
    min_flight_frames: int = 6
    max_on_blade_fraction: float = 0.7
    contact_gap_sigmas: float = 3.0
    contact_gap_margin_m: float = 0.004
    blade_margin_m: float = 0.015
    mic_gate_m: float = 0.04
    mic_match_s: float = 0.006
    mic_sigma_s: float = 0.001
    contact_window_s: float = 0.3
    knot_sigma_m: float = 0.001
    hop_evidence_chi2: float = 9.0
    liftoff_margin_mps2: float = 0.5
    edge_extrapolate_s: float = 0.05
    support_measured_s: float = 1.5 / 60.0
    support_bridge_s: float = 0.1
    law_alpha_sigma: float = 0.03
    law_floor_mps: float = 0.03
    law_move_sigmas: float = 3.0

    RANGES: ClassVar[dict[str, Range]] = {
        "gravity_mps2": positive(), "ball_radius_m": positive(), "restitution": Range(0.0, 1.0, open_lo=True),
        "restitution_sigma": positive(), "rolling_factor": Range(0.0, 1.0, open_lo=True), "blade_s_min_m": Range(0.0),
        "blade_s_max_m": positive(), "blade_half_width_m": positive(), "threshold_dn": Range(0.0, 255.0),
        "min_pixels": at_least(1), "sigma_px": positive(), "max_reproj_px": positive(), "gate_chi2": positive(),
        "tukey_c": positive(), "min_flight_frames": at_least(2),
        "max_on_blade_fraction": Range(0.0, 1.0, open_lo=True), "contact_gap_sigmas": positive(),
        "contact_gap_margin_m": Range(0.0), "blade_margin_m": Range(0.0), "mic_gate_m": positive(),
        "mic_match_s": positive(), "mic_sigma_s": positive(), "contact_window_s": positive(),
        "knot_sigma_m": positive(), "hop_evidence_chi2": Range(0.0), "liftoff_margin_mps2": Range(0.0),
        "edge_extrapolate_s": Range(0.0),
        "support_measured_s": positive(), "support_bridge_s": positive(), "law_alpha_sigma": Range(0.0),
        "law_floor_mps": positive(), "law_move_sigmas": Range(0.0)}

    def __post_init__(self) -> None:
        check(self, "estimate", EstimateError)
        if self.blade_s_max_m <= self.blade_s_min_m:
            raise EstimateError(f"estimate blade_s_max_m: expected a number > blade_s_min_m "
                                f"({self.blade_s_min_m:g}), got {self.blade_s_max_m!r}")
        if self.support_bridge_s < self.support_measured_s:
            raise EstimateError(f"estimate support_bridge_s: expected a number >= support_measured_s "
                                f"({self.support_measured_s:g}), got {self.support_bridge_s!r}")

    @classmethod
    def from_config(cls, cfg: Any, **overrides: Any) -> "EstimateConfig":
        """Parameters for a rig described by a ``pipeline.params.SimConfig``."""
        ph, rb, ob, mic = cfg.physics, cfg.robot, cfg.observer, cfg.microphone
        base = dict(gravity_mps2=ph.gravity_mps2, ball_radius_m=ph.ball_radius_m, restitution=ph.restitution,
                    rolling_factor=ph.rolling_factor,
                    blade_s_min_m=rb.blade_s_min_m, blade_s_max_m=rb.blade_s_max_m,
                    blade_half_width_m=rb.blade_half_width_m, threshold_dn=ob.threshold_dn,
                    sigma_px=max(cfg.cameras.centroid_jitter_px, 0.1), mic_sigma_s=max(mic.jitter_s, 1e-4))
        base.update(overrides)
        return cls(**base)

