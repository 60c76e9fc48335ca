"""Offline re-estimation of the ball states of one episode (DESIGN.md stage 3).

Input: the ball detections of both cameras at the frame times (found again from the
pixels by a whole-frame search, ``detect_frames``, or the recorded blob channel), the
stereo calibration, the measured joint angles (the paddle pose) and the microphone
events. Output (``reestimate_episode``): the ``states`` table, one row per frame time,
and the ``impacts_reestimated`` table. Pure computation: arrays in, frozen dataclasses
and pandas DataFrames out, no files, no clock, nothing random.

Units: metres, seconds, m/s, pixels; table times ``t_ns`` are int64 nanoseconds on the
recording's clock, internal times are float seconds since the episode's first frame.

Method (SCIENCE.md "Ball flight and impacts"):

1. Measurements. Each camera's centroid is undistorted and the pair triangulated
   (``measurements``, ``pipeline.camera``); a pair whose reprojection error exceeds ``max_reproj_px``
   is not used. Each point gets the information matrix J^T J / sigma_px^2 of the
   linearised stereo projection J (4x3, px/m) at the point, so fits weigh the depth
   direction (poorly seen) less than the image directions.
2. Segmentation (``track``, ``segmentation``), frame by frame in time order. A flight epoch starts from
   four consistent points (a robust seed) and grows while each new point agrees with
   the ballistic fit (Mahalanobis distance^2 below ``gate_chi2``). It ends
   * at an impact: the fitted trajectory reaches the moving blade (the exact root of the
     ball-surface-to-blade distance along the fit and the measured paddle motion, inside
     the blade rectangle) and the next points do not continue the fit;
   * at a microphone event with the fitted ball within ``mic_gate_m`` of the blade,
     when the next points do not continue the fit;
   * at a break found from the track alone (a poke, a missed impact the fit did not
     foresee): two successive points off the fit. A single point off the fit whose
     successors agree is an outlier.
   Flights shorter than ``min_flight_frames`` frames or lying mostly on the blade, and
   the runs of points on the blade between flights, form contact epochs: the ball rests,
   rolls or hops lower than the measurement noise can resolve. An episode where neither
   is found, but whose four or more usable frames one arc holds (a ball falling past the
   blade, seen at the start and the end), is that one flight.
3. First fits (``flights``, ``segmentation``). Each flight epoch is fitted by weighted least squares with known gravity,
   iteratively reweighted (Tukey biweight on the Mahalanobis distance, ``tukey_c``) so
   outlier detections lose their weight; the events between epochs are timed by the
   blade roots of the fits on both sides and the microphone (``match_mic``: an event and
   a microphone event within ``mic_match_s`` are one impact); frames are reassigned to
   the epochs by those times until nothing moves.
4. Hops (``hops``). After a landing, the microphone events within the settling
   time of the decaying bounces are hops from the blade to the blade, kept where the
   frames do not contradict them (``hop_evidence_chi2``); each becomes a flight epoch.
   Where the frames refuse the arc to the next heard event, or none is left, a hop whose
   landing the microphone missed is found from the frames (the arc leaving the blade meets
   it again), or, at the episode's end, a hop still in flight. Double hits
   (``doublehits``): a heard event shortly after an impact, unmatched, is a second hit
   when a hop to it and a new arc from it fit the flight's frames better than one arc;
   one shortly before an impact that ends a flight is a first hit when the arc onto the
   blade there and a hop from it to the impact fit better than the arc onto the impact
   (so is, with more evidence asked, the arc's own blade root: an unheard first hit).
5. Joint fits (``chains``). Every run of consecutive flights is fitted together
   with the times of the events between and around them: flights meet at their impacts,
   the ball is on the blade at each impact (not at a break), a heard impact's time is
   pinned within ``mic_sigma_s``; Gauss-Newton over the fits and the times, Tukey
   reweighting of the frames. A short flight (fewer than ``min_flight_frames`` frames)
   into the episode's first impact or out of its last also gets the velocity the impact
   law gives it from the arc on the other side (the tangential part kept), so its few
   frames do not decide it alone; the law's restitution is the episode's estimate
   (``restitution``: from its heard impacts between resolved flights, fitted jointly
   without the law first; its prior the configured ``restitution`` of sigma
   ``restitution_sigma`` in a run's first episode, else the run's estimate pooled over its
   earlier episodes, ``RunRestitution``, passed as ``reestimate_episode(prior=...)``), its
   sigma added to the law's uncertainty. Every other impact
   or hop between two flights of a run is fitted again with that law between them
   (uncertainty ``law_alpha_sigma`` times the normal speed, ``law_floor_mps``) where the
   fit without it does not contradict it and it does not move the event's time by more
   than ``law_move_sigmas`` sigmas, and not at an event without a microphone event: a
   flight of a few frames after an impact (a low hop) then takes its velocity from the
   arc before.
6. Contact epochs are smoothed in the blade plane (``contact``): the points in
   blade coordinates (arm distance s, lateral w), minus the double integral of the
   rolling acceleration, are fitted by a robust local quadratic in time (half window
   ``contact_window_s``); the state is s a + w l + r n on the measured blade, its
   velocity s' a + w' l + omega x p.
7. Microphone events are ``mic_confirmed`` (an impact of the track, a hop) or
   ``mic_rejected``; impacts of the track without one are ``track_found``.

The modules of this package, in the order of the steps: ``params`` (constants,
``EstimateConfig``, ``EstimateError``), ``measurements``, ``flights`` (ballistic fits),
``blade`` (the measured paddle), ``track`` (seeding and growing flights), ``segmentation``,
``leadflight`` (the short flight before the first epoch; an unheard impact just before the first frame), ``tailflight`` (the short
flight after the last), ``hops``, ``kicks`` (hops of a resting ball hit again, or lifted
off: ``liftoff``), ``contact``,
``doublehits``, ``restitution`` (the restitution the law uses), ``chains``, ``sides`` (the frames next to an event: the mean over both sides), ``result``
(the tables), ``episode`` (``reestimate_episode``), and ``readback`` (the state at any
time from the tables, for the later stages).
"""

from __future__ import annotations

from .episode import reestimate_episode
from .measurements import Measurements, detect_frames, triangulate_detections
from .params import (EPOCH_CONTACT, EPOCH_FLIGHT, EPOCH_KIND_NAMES, EPOCH_NONE, KIND_BREAK, KIND_CONTACT_BEGINS,
                     KIND_CONTACT_ENDS, KIND_HOP, KIND_IMPACT, KIND_NAMES, SOURCE_MIC_CONFIRMED, SOURCE_MIC_REJECTED,
                     SOURCE_TRACK_FOUND, EstimateError, EstimateConfig)
from .readback import EpochSpans, EventArrays, StateArrays, epoch_spans, states_at
from .restitution import RunRestitution
from .result import IMPACTS_COLUMNS, STATES_COLUMNS, Epoch, EpisodeEstimate

__all__ = ["EPOCH_CONTACT", "EPOCH_FLIGHT", "EPOCH_KIND_NAMES", "EPOCH_NONE", "IMPACTS_COLUMNS", "KIND_BREAK",
           "KIND_CONTACT_BEGINS", "KIND_CONTACT_ENDS", "KIND_HOP", "KIND_IMPACT", "KIND_NAMES", "SOURCE_MIC_CONFIRMED",
           "SOURCE_MIC_REJECTED", "SOURCE_TRACK_FOUND", "STATES_COLUMNS",
           "EpisodeEstimate", "Epoch", "EpochSpans", "EstimateError", "EstimateConfig", "EventArrays",
           "Measurements", "RunRestitution", "StateArrays", "detect_frames", "epoch_spans", "reestimate_episode", "states_at",
           "triangulate_detections"]
