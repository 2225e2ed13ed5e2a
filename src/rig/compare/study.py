"""What the comparative study runs: the paper's references × controllers × plant/gain pairs.

Each run is a `Task`: everything needed to build one `rig.host.run.Run` on the embedded simulated
rig (lockstep, seeded) in any process. The references are the paper's section-4 signals, with the
same [trajectory] tables as hil/experiments/*.toml (a test keeps them in step); only the durations
are budgeted for the study: the full stack runs a few times faster than real time per core and the
whole study has to fit in about a minute on two cores.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rig.emulator.faults import EmulatorConfigError, fault_event
from rig.trajectory import make_reference

CONTROLLERS = ("pid", "smc", "absmc")
SEED = 1
ACCEL_CAP_S = 12.0  # acceleration references run their natural length, capped here


@dataclass(frozen=True)
class Config:
    """A plant the emulator runs and the gain set the controllers use on it."""

    plant: str
    gain_set: str

    @property
    def key(self) -> str:
        return f"{self.plant}-plant-{self.gain_set}-gains"

    @property
    def label(self) -> str:
        return f"{self.plant} plant, {self.gain_set} gains"


# The bench plant with the gains made for it; the paper's plant with the paper's gains (do they
# survive the stack's 0.3 ms dead time and the observer?); the paper's plant with the bench gains;
# the bench plant with the gains `rig tune` found on it (data/gains/tuned.toml, README).
CONFIGS = (Config("bench", "bench"), Config("paper", "paper"), Config("paper", "bench"),
           Config("bench", "tuned"))
PRIMARY = CONFIGS[0]


@dataclass(frozen=True)
class ReferenceSpec:
    """One of the paper's references: the experiment's [trajectory] table and its budget."""

    key: str
    trajectory: dict[str, Any]
    duration_s: float | None  # None: the reference's natural length, capped at ACCEL_CAP_S
    quick_s: float
    metrics_start_s: float
    quick_start_s: float


REFERENCES: dict[str, ReferenceSpec] = {
    r.key: r
    for r in (
        ReferenceSpec("sine", {"kind": "sine", "amplitude_m": 0.060, "frequency_hz": 1.0,
                               "ramp_s": 0.5}, 5.0, 1.5, 0.5, 0.5),
        ReferenceSpec("multisine", {"kind": "multisine", "amplitudes_m": [0.060, 0.030],
                                    "frequencies_hz": [1.0, 2.5]}, 5.0, 1.5, 0.5, 0.5),
        ReferenceSpec("quasi-sine", {"kind": "quasi-sine", "amplitude_m": 0.030,
                                     "frequency_hz": 10.0}, 3.0, 1.0, 0.5, 0.5),
        ReferenceSpec("quasi-sine-1hz", {"kind": "quasi-sine-1hz", "amplitude_m": 0.030},
                      5.0, 1.5, 0.5, 0.5),
        ReferenceSpec("step", {"kind": "step", "amplitude_m": 0.050, "prefilter_hz": 2.0,
                               "t_step_s": 0.5}, 3.0, 2.0, 0.0, 0.0),
        ReferenceSpec("stochastic", {"kind": "stochastic", "amplitude_m_s2": 5.0,
                                     "f_low_hz": 1.0, "f_high_hz": 30.0, "duration_s": 10.0,
                                     "seed": 1}, None, 2.5, 1.0, 1.0),
        ReferenceSpec("el-centro", {"kind": "el-centro", "max_displacement_m": 0.10},
                      None, 2.5, 1.0, 1.0),
    )
}

# Paper Fig. 7, hil/experiments/sine-disturbance.toml: 400 N at 1 Hz plus a 300 N load step. The
# experiment file steps at 5 s of 10; the study's 6 s run steps at 3 s (quick: 2 s, step at 1.2 s).
DISTURBANCE = {"amplitude_N": 400.0, "frequency_hz": 1.0, "force_N": 300.0}
DISTURBANCE_RUN = {"duration_s": 6.0, "step_s": 3.0, "quick_s": 2.0, "quick_step_s": 1.2}

# Paper Fig. 8: ABSMC on sines of other amplitudes (at 1 Hz) and frequencies (at 60 mm).
SWEEP_AMPLITUDES_M = (0.060, 0.075, 0.090)
SWEEP_FREQUENCIES_HZ = (0.5, 1.0, 2.0)
SWEEP_CONFIGS = (CONFIGS[0], CONFIGS[1])


@dataclass(frozen=True)
class Task:
    """One run of the study, picklable so a spawned worker can build and execute it."""

    name: str
    group: str  # "table" | "disturbance" | "sweep"
    reference: str
    controller: str
    config: Config
    duration_s: float
    metrics_start_s: float
    trajectory: dict[str, Any]
    disturbance: dict[str, Any] | None = None
    record: bool = False
    point: dict[str, float] = field(default_factory=dict)

    def experiment_table(self) -> dict[str, Any]:
        """The experiment as `rig.config.parse_experiment` reads it from a TOML file."""
        table: dict[str, Any] = {
            "name": self.name,
            "duration_s": self.duration_s,
            "controller": {"name": self.controller, "gain_set": self.config.gain_set},
            "trajectory": dict(self.trajectory),
            "metrics": {"start_s": self.metrics_start_s},
        }
        if self.disturbance is not None:
            table["disturbance"] = dict(self.disturbance)
        return table

    def rig_table(self) -> dict[str, Any]:
        """The embedded rig: its own virtual channel, the emulator in lockstep with a seed."""
        return {
            "name": f"compare-{self.config.plant}",
            "bus": {"interface": "virtual", "channel": f"compare-{self.name}"},
            "model": {"plant": "paper"},
            "emulator": {"plant": self.config.plant, "mode": "lockstep", "seed": SEED},
        }


def natural_length_s(spec: ReferenceSpec) -> float | None:
    """The reference's own length (acceleration records), None for periodic references."""
    traj = dict(spec.trajectory)
    return make_reference(traj.pop("kind"), **traj).duration_s


def run_duration_s(spec: ReferenceSpec, quick: bool) -> float:
    """How long the study runs a reference: its budget, or an acceleration record's natural
    length capped at ACCEL_CAP_S (tools/identify_tune.py scores on the same lengths)."""
    if quick:
        return spec.quick_s
    if spec.duration_s is not None:
        return spec.duration_s
    natural = natural_length_s(spec)
    return min(ACCEL_CAP_S, natural) if natural else ACCEL_CAP_S


def _sine(amplitude_m: float, frequency_hz: float) -> dict[str, Any]:
    return {**REFERENCES["sine"].trajectory, "amplitude_m": amplitude_m,
            "frequency_hz": frequency_hz}


def table_name(reference: str, config: Config, controller: str) -> str:
    return f"{reference}-{config.key}-{controller}"


def disturbance_name(config: Config, controller: str) -> str:
    return f"disturbance-{config.key}-{controller}"


def sweep_name(config: Config, amplitude_m: float, frequency_hz: float) -> str:
    if amplitude_m == 0.060 and frequency_hz == 1.0:
        return table_name("sine", config, "absmc")  # the Table 2 run is the sweep's centre
    return f"sweep-{amplitude_m * 1e3:g}mm-{frequency_hz:g}hz-{config.key}-absmc"


def sweep_points() -> list[tuple[float, float]]:
    """(amplitude, frequency) of Fig. 8: the amplitude row at 1 Hz, the frequency row at 60 mm."""
    points = [(a, 1.0) for a in SWEEP_AMPLITUDES_M]
    points += [(0.060, f) for f in SWEEP_FREQUENCIES_HZ if f != 1.0]
    return points


def combined_profile_available() -> bool:
    """Does the emulator know the 'combined' load profile (sine + offset + step) `rig run` asks
    for? Without it the study falls back to the 'sine' profile and says so."""
    try:
        fault_event({"kind": "load_force", "profile": "combined"}, "rig compare")
    except EmulatorConfigError:
        return False
    return True


def disturbance_table(step_s: float) -> dict[str, Any]:
    """The experiment's [disturbance] table; 'sine' alone (no load step) on an older emulator."""
    if combined_profile_available():
        return {**DISTURBANCE, "step_s": step_s}
    return {"profile": "sine", "amplitude_N": DISTURBANCE["amplitude_N"],
            "frequency_hz": DISTURBANCE["frequency_hz"]}


def disturbance_runs(quick: bool) -> list[tuple[Config, str, bool]]:
    """(config, controller, recorded): all three on the bench; ABSMC alone on the paper's plant
    (model = plant there, so F̂ can be judged against the true disturbance alone)."""
    runs = [(PRIMARY, c, c == "absmc") for c in CONTROLLERS]
    if not quick:
        runs += [(CONFIGS[1], "absmc", True), (CONFIGS[2], "absmc", True)]
    return runs


def build_tasks(quick: bool) -> list[Task]:
    """Every run of the study; `quick` keeps the primary configuration and short durations.

    Recorded runs (per-cycle data read back for u spectra and F̂): the sines and the ABSMC
    disturbance runs.
    """
    configs = (PRIMARY,) if quick else CONFIGS
    tasks: list[Task] = []
    for config in configs:
        for spec in REFERENCES.values():
            duration = run_duration_s(spec, quick)
            start = spec.quick_start_s if quick else spec.metrics_start_s
            for controller in CONTROLLERS:
                tasks.append(Task(
                    table_name(spec.key, config, controller), "table", spec.key, controller,
                    config, duration, start, dict(spec.trajectory),
                    record=spec.key == "sine",
                ))
    sine = REFERENCES["sine"]
    d_run = DISTURBANCE_RUN
    for config, controller, recorded in disturbance_runs(quick):
        step_s = d_run["quick_step_s"] if quick else d_run["step_s"]
        tasks.append(Task(
            disturbance_name(config, controller), "disturbance", "sine", controller, config,
            d_run["quick_s"] if quick else d_run["duration_s"],
            sine.quick_start_s if quick else sine.metrics_start_s, dict(sine.trajectory),
            disturbance=disturbance_table(step_s), record=recorded,
        ))
    for config in (SWEEP_CONFIGS[:1] if quick else SWEEP_CONFIGS):
        for amplitude, frequency in sweep_points():
            name = sweep_name(config, amplitude, frequency)
            if name == table_name("sine", config, "absmc"):
                continue
            tasks.append(Task(
                name, "sweep", "sine", "absmc", config,
                sine.quick_s if quick else sine.duration_s,
                sine.quick_start_s if quick else sine.metrics_start_s,
                _sine(amplitude, frequency),
                point={"amplitude_m": amplitude, "frequency_hz": frequency},
            ))
    return tasks
