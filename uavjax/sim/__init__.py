"""The batched world: encounter sampling (recordings placed for it by `replay`; the MIT LL
encounter model, `encounter_model`, paired and weighted by `uncor`; `encounter_set`), ADS-B
reports, vehicle dynamics, intruder tracking (a Kalman filter, or the interacting
multiple model of `imm`), the safety metrics and conflict detection
over a recording (`traffic`), plus
`Setup` (what one run is), which every wing imports.

Axis convention: the world is TIME-MAJOR. Per scenario, everything that varies over time
has the step first: `Scenario.intruder` (T+1, I, 2d), `Reports` and `Track` (T+1, I, ...);
a batch adds leading axes in front. Time-major keeps each step's (vehicles, intruders)
block contiguous for `lax.scan`, the choice that made the tracker fast. Plans and flights
(`Trajectory`, the relaxation, `verify.Plan`) are per vehicle, (C, T+1, ...), as the
verifier's contract is; the safety metrics are the one place that turns a flight time-major.
"""

from .._lazy import exports

__getattr__, __dir__, __all__ = exports(__name__, {
    ".adsb": ("AdsbConfig", "Reports", "recorded_reports", "sample_reports"),
    ".dynamics": ("Trajectory", "VehicleLimits", "discretize", "rollout"),
    ".encounter_model": ("EncounterModel", "ModelFileError", "ModelTrack", "read_model", "sample_track",
                         "sample_tracks"),
    ".encounter_set": ("EncounterSet", "EncounterSetError", "read_encounter_set"),
    ".imm": ("ImmModel",),
    ".recording": ("Recording", "RecordingError", "read_recording"),
    ".replay": ("ReplayTraffic", "replay_traffic"),
    ".safety": ("Metrics", "SafetyConfig", "evaluate", "well_clear_violation"),
    ".scenario": ("Scenario", "ScenarioConfig", "sample", "sample_one"),
    ".setup": ("PlannerConfig", "Setup"),
    ".uncor": ("PairingDraws", "first_accepted", "pair"),
    ".tracking": ("Track", "TrackerConfig", "axis_models", "predict", "track", "track_batch"),
    ".traffic": ("TrafficConfig", "TrafficStates", "detect", "states"),
})
