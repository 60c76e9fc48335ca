"""The one error root of dpp. Every error the project raises on purpose derives from
DppError and carries the offending values in its message."""


class DppError(Exception):
    """Root of all dpp errors."""


class ConfigError(DppError):
    """A configuration value (TOML file, command flag) is unknown, mistyped or out of range."""


class ThresholdsError(DppError):
    """A thresholds file is malformed: wrong version, unknown/missing key, bad value."""


class StateError(DppError):
    """A ball-state estimate is unusable (NaN or infinite components), or what a live loop
    is handed cannot be (pipeline.controller.Controller.step, pipeline.observer_deliver.LiveObserver:
    a non-finite value, a wrong shape, a time in the future or out of order); the object
    refusing it is unchanged."""


class RecordingError(DppError):
    """A recording cannot be written or read as the dpp recording contract requires."""


class DeploymentError(DppError):
    """A deployment file is malformed: wrong version, unknown/missing key, bad behaviour."""
