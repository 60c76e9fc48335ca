"""The dataset contract: table names, their Arrow schemas and the dataset schema version.

A dpp dataset (made by ``dpp ingest``, read with ``ingest.dataset.Dataset``) holds one
folder of Parquet files per table. Every table has ``run_id`` (first 16 hex digits of
the SHA-256 of the recording's bytes) and, except ``runs`` and ``calibrations``,
``episode`` (the recording's episode number, -1 for data outside any episode). Sample
times ``t_ns`` are int64 nanoseconds since the recording start (the log time of the
recording's first message, kept in ``runs.start_log_time_ns``; 0 for simulator runs, so
there ``t_ns`` equals the recorded log time). Column names carry their units: the name
suffixes of ``UNITS``; the few columns without a suffix are in ``COLUMN_UNITS``
(``column_unit`` gives any column's unit, "1" for dimensionless, None for text, flags and
identifiers). ``describe()`` is the machine-readable form written to ``dataset.json``.
Every Parquet file carries the key-value metadata ``dpp.table`` and ``dpp.schema_version``
(``SCHEMA_VERSION``).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pyarrow as pa

from pipeline.columns import STATE_COLUMNS, VARIANCE_COLUMNS

SCHEMA_VERSION = "1"
"""Version of the dataset contract (tables, columns, layout)."""

_S = pa.string()
_LS = pa.large_string()
_I64 = pa.int64()
_F64 = pa.float64()
_F32 = pa.float32()
_B = pa.bool_()
_I8 = pa.int8()
_LIST = pa.list_(pa.float64())


def _each(names: tuple[str, ...], dtype: pa.DataType) -> list[tuple[str, pa.DataType]]:
    """The columns ``names`` (pipeline.columns), all of one type."""
    return [(n, dtype) for n in names]


_STATE = [
    ("run_id", _S), ("episode", _I64), ("t_ns", _I64),
    *_each(STATE_COLUMNS, _F64), *_each(VARIANCE_COLUMNS, _F32),
    ("valid", _B), ("contact", _B),
    ("finite", _B),
]

_COLUMNS: dict[str, list[tuple[str, pa.DataType]]] = {
    # one row per recording
    # path: the recording's absolute path when it was last ingested or relocated; rel_path: the
    # same file relative to the dataset folder ('/'-separated; null when none exists: another
    # drive, or nothing but the filesystem root in common), tried first when reading frames
    "runs": [
        ("run_id", _S), ("path", _S), ("rel_path", _S), ("size_bytes", _I64), ("sha256", _S), ("status", _S), ("complete", _B),
        ("source", _S), ("seed", _S), ("software_version", _S), ("schema_version", _S), ("frame_encoding", _S),
        ("thresholds_sha256", _S), ("config_json", _S), ("thresholds_json", _S), ("created_by", _S),
        ("calibration_json", _S), ("metadata_json", _S),
        ("start_log_time_ns", _I64), ("duration_s", _F64), ("n_episodes", _I64), ("n_messages", _I64),
    ],
    # one row per episode (from its start and end markers and the counts of its samples)
    "episodes": [
        ("run_id", _S), ("episode", _I64), ("seed", pa.uint64()),
        ("start_t_ns", _I64), ("end_t_ns", _I64), ("duration_s", _F64),
        ("outcome", _S), ("outcome_code", _I8), ("time_to_rest_s", _F64), ("complete", _B),
        ("x0_m", _F64), ("y0_m", _F64), ("z0_m", _F64), ("vx0_mps", _F64), ("vy0_mps", _F64), ("vz0_mps", _F64),
        ("n_observer", _I64), ("n_modes", _I64), ("n_switches", _I64), ("n_joints", _I64),
        ("n_mic_impacts", _I64), ("n_truth_impacts", _I64), ("n_pokes", _I64),
        ("n_frames_left", _I64), ("n_frames_right", _I64),
    ],
    "observer": _STATE,
    "truth": _STATE,
    "modes": [
        ("run_id", _S), ("episode", _I64), ("t_ns", _I64),
        ("mode", _I8), ("eta_jpkg", _F64), ("phi_m", _F64), ("kappa_mps", _F64), ("switched", _B),
        ("thresholds_version", _S), ("k1_jpkg", _F64), ("k2_m", _F64), ("k3_mps", _F64), ("k4_jpkg", _F64),
    ],
    # runs of a deployment file (/controller/behaviour): the behaviour that ran at each mode
    # sample (its index in the run's behaviour names, dpp.run behaviour_names: priority order,
    # then "hold"; and its name), the features about that behaviour's own goal point (NaN for
    # hold), switched where the behaviour changed. No rows for runs of a thresholds file,
    # whose behaviour is the mode (palm, catch, juggle)
    "behaviours": [
        ("run_id", _S), ("episode", _I64), ("t_ns", _I64), ("behaviour", _I8), ("behaviour_name", _S),
        ("eta_jpkg", _F64), ("phi_m", _F64), ("kappa_mps", _F64), ("switched", _B),
    ],
    # the control step's input at every servo tick: step time, time of the newest measurement in
    # the estimate, the estimate for the step time, the observer's validity flag
    # (float32: see FLOAT32_COLUMNS; the bit-exact inputs for a replay are in the recording)
    "control_inputs": [
        ("run_id", _S), ("episode", _I64), ("t_ns", _I64), ("estimate_t_ns", _I64),
        *_each(STATE_COLUMNS, _F32), ("valid", _B),
    ],
    "blobs": [
        ("run_id", _S), ("episode", _I64), ("camera", _S), ("t_ns", _I64),
        ("u_px", _F32), ("v_px", _F32), ("mass", _F32), ("found", _B),
        ("window_u_px", _F32), ("window_v_px", _F32), ("window_half_px", _F32),
    ],
    # (float32: see FLOAT32_COLUMNS)
    "joints": [
        ("run_id", _S), ("episode", _I64), ("t_ns", _I64),
        ("phi_ref_rad", _F32), ("theta_ref_rad", _F32), ("psi_ref_rad", _F32),
        ("phi_rad", _F32), ("theta_rad", _F32), ("psi_rad", _F32),
        ("phi_ref_radps", _F32), ("theta_ref_radps", _F32), ("psi_ref_radps", _F32),
        ("phi_radps", _F32), ("theta_radps", _F32), ("psi_radps", _F32),
    ],
    # microphone impacts: detection time and peak amplitude (full scale 1)
    "impacts": [("run_id", _S), ("episode", _I64), ("t_ns", _I64), ("amplitude", _F64)],
    # simulator impacts: impulse per mass (m/s), ball position, normal speed relative to the
    # paddle, kind 0 impact / 1 contact begins / 2 contact ends
    "truth_impacts": [
        ("run_id", _S), ("episode", _I64), ("t_ns", _I64), ("impulse_mps", _F64),
        ("x_m", _F64), ("y_m", _F64), ("z_m", _F64), ("vn_rel_mps", _F64), ("kind", _I8),
    ],
    "pokes": [("run_id", _S), ("episode", _I64), ("t_ns", _I64),
              ("dvx_mps", _F64), ("dvy_mps", _F64), ("dvz_mps", _F64)],
    # paddle pose world -> paddle: translation (m) and rotation quaternion (x, y, z, w)
    "paddle": [("run_id", _S), ("episode", _I64), ("t_ns", _I64),
               ("tx_m", _F64), ("ty_m", _F64), ("tz_m", _F64),
               ("qx", _F64), ("qy", _F64), ("qz", _F64), ("qw", _F64)],
    # frame index: where each frame's message payload lives in the recording. chunk_offset:
    # file offset of the chunk record (-1: the message is outside any chunk);
    # message_offset: offset of the payload in the decompressed chunk (or in the file);
    # size_bytes: payload size. frame_index counts the camera's frames from 0.
    "frames": [
        ("run_id", _S), ("episode", _I64), ("camera", _S), ("t_ns", _I64), ("frame_index", _I64),
        ("encoding", _S), ("chunk_offset", _I64), ("message_offset", _I64), ("size_bytes", _I64),
    ],
    # static camera poses (foxglove.FrameTransform on /camera/<c>/transform, see ingest.recording.channels):
    # parent frame "world", child camera_<c>; translation the camera centre (m), rotation the
    # camera's axes in the world as a quaternion (x, y, z, w). No rows for recordings made
    # before these channels existed (the extrinsics are then in runs.calibration_json only)
    "camera_transforms": [
        ("run_id", _S), ("camera", _S), ("t_ns", _I64), ("parent_frame_id", _S), ("child_frame_id", _S),
        ("tx_m", _F64), ("ty_m", _F64), ("tz_m", _F64), ("qx", _F64), ("qy", _F64), ("qz", _F64), ("qw", _F64),
    ],
    # camera calibrations (foxglove.CameraCalibration): K 3x3, R 3x3, P 3x4 row-major (px)
    "calibrations": [
        ("run_id", _S), ("camera", _S), ("t_ns", _I64), ("frame_id", _S), ("width_px", _I64), ("height_px", _I64),
        ("distortion_model", _S), ("D", _LIST), ("K_px", _LIST), ("R", _LIST), ("P_px", _LIST),
    ],
}

# derived tables written by the offline stages (``Dataset.write_derived``), one part per run
_DERIVED_COLUMNS: dict[str, list[tuple[str, pa.DataType]]] = {
    # re-estimated ball states (pipeline.reestimate.STATES_COLUMNS), one row per frame time;
    # support: measured / bridged / extrapolated / none (pipeline.support), support_gap_s the
    # time to the nearest measurement the state rests on
    "states": [
        ("run_id", _S), ("episode", _I64), ("t_ns", _I64),
        *_each(STATE_COLUMNS, _F64), *_each(VARIANCE_COLUMNS, _F64),
        ("epoch", _I64), ("epoch_kind", _S), ("support", _S), ("support_gap_s", _F64),
        ("residual_m", _F64), ("outlier", _B), ("found_left", _B), ("found_right", _B), ("n_cameras", _I64),
    ],
    # re-estimated impacts (pipeline.reestimate.IMPACTS_COLUMNS), one row per impact found; source mic / fit,
    # kind impact / contact_begin / contact_end; the ball's velocity before and after it, vn the normal part;
    # the episode's restitution estimate the impact law used (with its sigma) and the one this impact measured
    # (pipeline.reestimate.restitution; NaN where it gave none; weight 0: an outlier of the robust estimate);
    # the prior the episode's estimate started from (the configured value for a run's first episode, else the
    # run's pooled estimate of its earlier episodes: RunRestitution).
    # (Text columns of the tables below are large_string: pandas' str dtype; states above are string.)
    "impacts_reestimated": [
        ("run_id", _LS), ("episode", _I64), ("t_ns", _I64), ("sigma_s", _F64), ("source", _LS), ("kind", _LS),
        ("rejected", _B), ("mic_t_ns", _I64), ("epoch_before", _I64), ("epoch_after", _I64),
        ("x_m", _F64), ("y_m", _F64), ("z_m", _F64),
        ("vx_before_mps", _F64), ("vy_before_mps", _F64), ("vz_before_mps", _F64),
        ("vx_after_mps", _F64), ("vy_after_mps", _F64), ("vz_after_mps", _F64),
        ("vn_before_mps", _F64), ("vn_after_mps", _F64),
        ("restitution", _F64), ("restitution_sigma", _F64), ("restitution_sample", _F64),
        ("restitution_sample_sigma", _F64), ("restitution_sample_weight", _F64),
        ("restitution_prior", _F64), ("restitution_prior_sigma", _F64),
    ],
    # the switching rule replayed at every mode sample (pipeline.relabel.RELABEL_COLUMNS): online and
    # relabelled mode (-1 none), agreement, the cause of a disagreement, the features online and
    # re-estimated with their sigmas, support (bit m: mode m possible within the uncertainty box), K1-K4
    "relabel": [
        ("run_id", _LS), ("episode", _I64), ("t_ns", _I64), ("online_mode", _I64), ("relabel_mode", _I64),
        ("agree", _B), ("exact", _B), ("ambiguous", _B), ("cause", _LS), ("online_switch", _B), ("spurious", _B),
        ("eta_online_jpkg", _F64), ("phi_online_m", _F64), ("kappa_online_mps", _F64),
        ("eta_jpkg", _F64), ("phi_m", _F64), ("kappa_mps", _F64),
        ("sigma_eta_jpkg", _F64), ("sigma_phi_m", _F64), ("sigma_kappa_mps", _F64),
        ("support", _I64), ("k1_jpkg", _F64), ("k2_m", _F64), ("k3_mps", _F64), ("k4_jpkg", _F64),
    ],
    # one row per relabelled episode: sample and switch counts, disagreements per cause
    # (pipeline.relabel.CAUSES); null where a run has no online modes to compare with
    "relabel_episodes": [
        ("run_id", _LS), ("episode", _I64), ("samples", _I64), ("agree", _I64), ("exact", _I64),
        ("online_switches", _I64), ("spurious_switches", _I64), ("hold_switches", _I64), ("relabel_switches", _I64),
        ("cause_no_estimate", _I64), ("cause_observer_invalid", _I64), ("cause_latency", _I64),
        ("cause_observer_error", _I64), ("cause_threshold_edge", _I64), ("cause_thresholds_differ", _I64),
        ("cause_unexplained", _I64),
    ],
    # the labelled invocations of dpp fit (pipeline.invocations.COLUMNS), one part for the dataset:
    # behaviour, its interval and start features, success, why it ended, and the K1 the catch labels used
    "invocations": [
        ("run_id", _LS), ("episode", _I64), ("behaviour", _LS), ("mode", _I64),
        ("start_t_ns", _I64), ("end_t_ns", _I64), ("duration_s", _F64),
        ("eta_jpkg", _F64), ("phi_m", _F64), ("kappa_mps", _F64), ("success", _B), ("end_reason", _LS),
        ("n_states", _I64), ("ends_in_loss", _B), ("starts_in_target", _B), ("start_dt_s", _F64),
        ("fitted_k1_jpkg", _F64),
    ],
}

UNITS: dict[str, str] = {
    "_ns": "ns", "_s": "s", "_m": "m", "_mps": "m/s", "_m2": "m^2", "_m2ps2": "(m/s)^2", "_rad": "rad",
    "_radps": "rad/s", "_px": "px", "_jpkg": "J/kg", "_bytes": "bytes",
}
"""Column-name suffix -> unit: the one place the units of the dataset are spelled."""

DIMENSIONLESS = "1"
COUNT = "count"
COLUMN_UNITS: dict[str, str] = {
    "qx": DIMENSIONLESS, "qy": DIMENSIONLESS, "qz": DIMENSIONLESS, "qw": DIMENSIONLESS,  # unit quaternion
    "amplitude": DIMENSIONLESS,  # microphone peak, full scale 1
    "D": DIMENSIONLESS, "R": DIMENSIONLESS,  # distortion coefficients, rectification rotation
    "mass": "DN",  # blob zeroth moment: sum of grey levels above the background
    "chunk_offset": "bytes", "message_offset": "bytes",  # places in the recording
    "frame_index": COUNT, "n_episodes": COUNT, "n_messages": COUNT,
}
"""Units of the columns whose name has no unit suffix (``n_*`` columns are counts)."""


FLOAT32_COLUMNS: dict[str, str] = {
    "joints": "encoder angles and rates and the servo references: float32 resolves 2.4e-7 rad at pi rad (a "
              "20-bit encoder resolves 6e-6 rad) and 1e-6 rad/s at 10 rad/s",
    "observer": "var_*: variances, kept to 7 significant digits",
    "truth": "var_*: variances (zero for the simulator's truth)",
    "blobs": "image coordinates, masses and windows: float32 in the recording too",
    "control_inputs": "the controller's ball estimate at every tick: float32 resolves 2.4e-7 m at 2 m and 1e-6 m/s "
                      "at 10 m/s, against the observer's ~4 mm position sigma; a bit-exact replay reads the "
                      "float64 inputs from the recording (ingest.recording.reader.batch_columns)",
}
"""Tables with float32 columns and why their precision suffices (relative rounding at most
2**-24, so ``dataset == float32(recording)`` exactly; the recordings hold float64 except
blobs and variances). Ball states, mode features and thresholds, impacts, pokes, paddle
poses and calibrations stay float64. A bit-exact replay of the controller reads its inputs
from the recording (README, 'Storage')."""

_POSE, _VAR = STATE_COLUMNS, VARIANCE_COLUMNS
_K = ("k1_jpkg", "k2_m", "k3_mps", "k4_jpkg")
FINITE: dict[str, tuple[str, ...]] = {
    "runs": ("duration_s",),
    "episodes": ("duration_s", "x0_m", "y0_m", "z0_m", "vx0_mps", "vy0_mps", "vz0_mps"),
    "observer": _POSE + _VAR, "truth": _POSE + _VAR,
    "modes": _K,
    "control_inputs": _POSE,
    "blobs": ("mass", "window_u_px", "window_v_px", "window_half_px"),
    "joints": tuple(n for n, _ in _COLUMNS["joints"][3:]),
    "impacts": ("amplitude",),
    "truth_impacts": ("impulse_mps", "x_m", "y_m", "z_m", "vn_rel_mps"),
    "pokes": ("dvx_mps", "dvy_mps", "dvz_mps"),
    "paddle": ("tx_m", "ty_m", "tz_m", "qx", "qy", "qz", "qw"),
    "camera_transforms": ("tx_m", "ty_m", "tz_m", "qx", "qy", "qz", "qw"),
    "states": _POSE + _VAR + ("support_gap_s",),
    "relabel": _K,
    "invocations": ("duration_s", "fitted_k1_jpkg"),
}
"""Float columns whose every value is finite (in ``observer`` and ``truth``: in the rows
flagged ``finite``, see ``FINITE_WHERE``). The others may hold NaN for what is missing: a
ball not found (blobs u_px), features not evaluated during a hold (modes), no rest
(episodes time_to_rest_s), no measurement under a state (states residual_m), no state
near an invocation's start (invocations eta_jpkg, ...), no re-estimate at a mode sample (relabel
sigma_*), an impact without both flights."""

FINITE_WHERE: dict[str, str] = {"observer": "finite", "truth": "finite"}
"""Tables whose ``FINITE`` columns are finite only in the rows where this flag is set."""

TIME_COLUMNS_DELTA = True
"""int64 columns (``t_ns``, ``*_t_ns``, offsets, counts) are written with the
DELTA_BINARY_PACKED encoding: sorted times become small deltas before zstd."""


def parquet_options(schema: pa.Schema) -> dict:
    """The Parquet writer settings of every dataset file written by ingest and compaction
    (``pyarrow.parquet.ParquetWriter``/``write_table`` keyword arguments): zstd; dictionary
    encoding for strings and ``episode`` (few distinct values); BYTE_STREAM_SPLIT for floats
    (measured values: their bytes split into streams compress better than plain);
    DELTA_BINARY_PACKED for the other int64 columns (sorted ``t_ns`` -> small deltas);
    column statistics (min/max) for every column, so readers skip row groups."""
    dictionary = [f.name for f in schema if pa.types.is_string(f.type) or f.name == "episode"]
    encoding = {}
    for f in schema:
        if pa.types.is_floating(f.type):
            encoding[f.name] = "BYTE_STREAM_SPLIT"
        elif f.type == pa.int64() and f.name != "episode" and TIME_COLUMNS_DELTA:
            encoding[f.name] = "DELTA_BINARY_PACKED"
    return {"compression": "zstd", "use_dictionary": dictionary, "column_encoding": encoding,
            "write_statistics": True}


def column_unit(name: str, dtype: pa.DataType | None = None) -> str | None:
    """The unit of a column named ``name``: from ``COLUMN_UNITS``, then ``n_*`` counts, then
    the longest matching suffix of ``UNITS``; None for text, flags and identifiers."""
    if name in COLUMN_UNITS:
        return COLUMN_UNITS[name]
    if dtype is not None and (pa.types.is_string(dtype) or pa.types.is_boolean(dtype)):
        return None
    if name.startswith("n_"):
        return COUNT
    for suffix in sorted(UNITS, key=len, reverse=True):
        if name.endswith(suffix):
            return UNITS[suffix]
    return None


TABLES: tuple[str, ...] = tuple(_COLUMNS)
"""Names of the tables ``dpp ingest`` writes."""

SIM_ONLY = ("truth", "truth_impacts", "pokes")
"""Tables with rows only for simulator runs."""


def schema(table: str) -> pa.Schema:
    """Arrow schema of ``table`` with its dpp key-value metadata."""
    try:
        cols = _COLUMNS[table]
    except KeyError:
        raise KeyError(f"unknown dpp table {table!r}; tables are {', '.join(TABLES)}") from None
    return pa.schema(cols, metadata={"dpp.table": table, "dpp.schema_version": SCHEMA_VERSION})


def columns(table: str) -> tuple[str, ...]:
    """Column names of ``table`` in order."""
    return tuple(name for name, _ in _COLUMNS[table])


def describe(table: str) -> list[dict[str, str | None]]:
    """The columns of an ingest or registered derived ``table``: [{"name", "dtype" (Arrow
    type as text), "unit"}], in order."""
    cols = _COLUMNS.get(table) or _DERIVED_COLUMNS.get(table)
    if cols is None:
        raise KeyError(f"unknown dpp table {table!r}; tables are {', '.join(TABLES + DERIVED)}")
    return [{"name": name, "dtype": str(dtype), "unit": column_unit(name, dtype)} for name, dtype in cols]


DERIVED: tuple[str, ...] = tuple(_DERIVED_COLUMNS)
"""Names of the derived tables with a registered schema."""


def derived_schema(table: str) -> pa.Schema:
    """Arrow schema of the derived table ``table`` (without the provenance metadata, which
    ``Dataset.write_derived`` adds)."""
    try:
        cols = _DERIVED_COLUMNS[table]
    except KeyError:
        raise KeyError(f"no registered schema for derived table {table!r}; registered: "
                       f"{', '.join(DERIVED)}") from None
    return pa.schema(cols, metadata={"dpp.table": table, "dpp.schema_version": SCHEMA_VERSION})


def derived_table(table: str, frames: list) -> pa.Table:
    """The rows of the pandas DataFrames ``frames`` (concatenated in order; an empty table
    when none has rows) as an Arrow table of the registered schema of the derived table
    ``table``. A column missing or not registered is a defect of the stage that made the
    frames: ValueError naming them."""
    import pandas as pd

    sch = derived_schema(table)
    frames = [f for f in frames if len(f)]
    if not frames:
        return sch.empty_table()
    df = frames[0] if len(frames) == 1 else pd.concat(frames, ignore_index=True)
    missing = [n for n in sch.names if n not in df.columns]
    extra = [c for c in df.columns if c not in sch.names]
    if missing or extra:
        raise ValueError(f"derived table {table}: expected the columns of ingest.tables ({', '.join(sch.names)}); "
                         f"missing {missing or 'none'}, not registered {extra or 'none'}")
    return pa.Table.from_pandas(df[list(sch.names)], schema=sch, preserve_index=False)


def derived_arrays(table: str, columns: dict, rows: int) -> pa.Table:
    """``derived_table`` from arrays: ``columns`` maps every column of the registered
    schema of ``table`` to an array of ``rows`` values or to one value for every row (e.g.
    the run_id of a per-run part); no pandas in between, the same values (NaN stored as
    null, as ``derived_table`` does) and the same ValueError for a column missing or not
    registered."""
    sch = derived_schema(table)
    missing = [n for n in sch.names if n not in columns]
    extra = [c for c in columns if c not in sch.names]
    if missing or extra:
        raise ValueError(f"derived table {table}: expected the columns of ingest.tables ({', '.join(sch.names)}); "
                         f"missing {missing or 'none'}, not registered {extra or 'none'}")
    arrays = []
    for f in sch:
        v = columns[f.name]
        if np.ndim(v) == 0:
            arrays.append(pa.repeat(pa.scalar(v, type=f.type), rows))
        else:
            arrays.append(pa.array(v, type=f.type, from_pandas=True))  # NaN -> null, as from pandas
    return pa.Table.from_arrays(arrays, schema=sch)


def run_kind(config_json: Any, source: Any = "sim") -> str:
    """The kind of a run from its row of ``runs``: 'throws' for ordinary runs, 'probe
    <behaviour>' for probe experiments (the recorded configuration's probe_behaviour), with
    the prefix 'rig ' for rig runs."""
    try:
        b = (json.loads(str(config_json or "{}")) or {}).get("probe_behaviour") or ""
    except (ValueError, AttributeError):
        b = ""
    kind = f"probe {b}" if b else "throws"
    return kind if str(source) != "rig" else f"rig {kind}"


def run_kinds(runs: Any) -> dict[str, str]:
    """run_id -> ``run_kind`` of every row of a runs table (columns run_id, config_json, source)."""
    return {str(r): run_kind(c, s) for r, c, s in zip(runs["run_id"], runs["config_json"], runs["source"])}


def run_deployment(metadata_json: Any) -> str:
    """The deployment file a run's controller ran, from its row of ``runs`` (the text
    recorded in dpp.run, carried in ``metadata_json``); "" for a run of a thresholds file."""
    try:
        run = (json.loads(str(metadata_json or "{}")) or {}).get("dpp.run") or {}
        return str(run.get("deployment_json") or "")
    except (ValueError, AttributeError):
        return ""


__all__ = ["COLUMN_UNITS", "DERIVED", "FINITE", "FINITE_WHERE", "FLOAT32_COLUMNS", "parquet_options", "SCHEMA_VERSION",
           "SIM_ONLY", "TABLES", "UNITS", "column_unit", "columns", "derived_arrays", "derived_schema", "derived_table",
           "describe",
           "run_deployment", "run_kind", "run_kinds", "schema"]
