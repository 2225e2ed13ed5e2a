"""rig margins: the bisection, the linear analysis on cases with a known answer, and the stack's
measured margins against the linear ones on a plant the full stack hosts (an integrator-like
actuator: ideal valve, no spring, no leakage, no friction, a well-damped 1 kg load)."""

from __future__ import annotations

import dataclasses
import math

import control
import numpy as np
import pytest

from rig.cli import main
from rig.config import load_rig
from rig.margins import loop_margins
from rig.margins.linear import host_model, plant_model
from rig.margins.linear import loop_margins as linear_loop
from rig.margins.measure import bisect, measure
from rig.margins.probe import Probe
from rig.plant import load_plant

T = 1e-3
PLANT = """name = "integrator"
m = 1.0
A = 3.14e-4
B = 1700.0
K = 0.0
beta_e = 5.0e8
Vt = 1.388e-4
Ct = 0.0
Cd = 0.6
w = 0.0820
ksv = 1.2e-5
rho = 900.0
Ps = 1.3e7
stroke = 0.25
delay_s = 0.0097
"""
RIG = """name = "integrator"
[bus]
interface = "virtual"
channel = "margins-test"
[model]
plant = "plant.toml"
[emulator]
plant = "plant.toml"
seed = 1
"""


def test_bisect_brackets_the_boundary_to_its_resolution():
    calls = []

    def unstable(x):
        calls.append(x)
        return x > 3.3

    b = bisect(unstable, 0.0, 10.0, 6)
    assert b.bounded and b.lo <= 3.3 < b.hi
    assert b.hi - b.lo == pytest.approx(10.0 / 2**6)
    assert b.probes == len(calls) == 7
    assert not bisect(lambda x: False, 0.0, 10.0, 3).bounded
    assert bisect(lambda x: True, 0.0, 10.0, 3).unstable_at_zero


def test_a_point_known_stable_starts_both_searches_there():
    """The tuner's set passed +6 dB and +1 ms: its reported bracket must not straddle them."""
    def run(_loop, gain=1.0, extra_delay_s=0.0):
        db = 20.0 * math.log10(gain)
        unstable = db > 6.05 or extra_delay_s > 1.02e-3
        e = np.full(100, 1.0 if unstable else 0.0)
        return Probe(np.zeros(100), e, np.zeros(100), T, None, 0)

    def detector(e, _xd, _period):
        return 0 if e.any() else None

    plain = measure(None, detector, 6, run)
    assert plain.gain.lo < plain.gain.value < 6.0 < plain.gain.hi  # 5.63 | 6.09: "5.9 dB"
    known = measure(None, detector, 6, run, stable_at=(6.0, 1e-3))
    assert 6.0 <= known.gain.lo <= 6.05 < known.gain.hi and known.gain.value > 6.0
    assert 1e-3 <= known.delay.lo <= 1.02e-3 < known.delay.hi


def test_linear_margins_of_a_sampled_integrator_with_delay_match_the_analytic_figures():
    """L(z) = K·T·z^-n/(z − 1): phase −π at ω = π/(2T(n + ½)), GM = 2·sin(ωT/2)/(K·T)."""
    k, n = 20.0, 10
    a = np.zeros((n + 1, n + 1))
    a[0, 0] = 1.0
    a[0, n] = T  # y_{k+1} = y_k + T·u_{k-n}
    for j in range(1, n):
        a[j + 1, j] = 1.0
    b = np.zeros((n + 1, 1))
    b[1, 0] = 1.0
    c = np.zeros((2, n + 1))
    c[0, 0] = 1.0
    plant = control.ss(a, b, c, np.zeros((2, 1)), T)
    host = control.ss([], [], [], [[-k, 0.0]], T)
    w = math.pi / (2 * T * (n + 0.5))
    gm = 2 * math.sin(w * T / 2) / (k * T)
    m = linear_loop(plant, host)
    assert m.closed_loop_stable
    assert m.gain_db == pytest.approx(20 * math.log10(gm), abs=0.05)
    # crossover where K·T/(2 sin(ωT/2)) = 1, phase margin π/2 − ωc·T·(n + ½)
    wc = 2 * math.asin(k * T / 2) / T
    pm = math.pi / 2 - wc * T * (n + 0.5)
    assert m.phase_deg == pytest.approx(math.degrees(pm), abs=0.2)
    assert m.delay_s == pytest.approx(pm / wc, rel=0.01)


def test_plant_linearisation_has_the_valve_flow_gain_at_low_frequency(tmp_path):
    (tmp_path / "plant.toml").write_text(PLANT)
    p = load_plant(str(tmp_path / "plant.toml"))
    kv = p.Cd * p.w * p.ksv * math.sqrt(p.Ps / p.rho) / p.A  # m/s per V at PL = 0
    plant = plant_model(p, T, 0.0003 + p.delay_s)
    w = 2 * math.pi * 0.5
    resp = control.frequency_response(plant[0, 0], [w])
    assert float(np.abs(resp.complex).ravel()[0]) * w == pytest.approx(kv, rel=0.02)


def test_stack_margins_agree_with_the_linear_loop(tmp_path):
    """Through the stack (bisection, 4 steps: 1.9 dB and 1.25 ms brackets) against the loop
    linearised from the same code; tolerance: the bracket plus 1 dB, and 2.5 ms."""
    (tmp_path / "plant.toml").write_text(PLANT)
    (tmp_path / "rig.toml").write_text(RIG)
    rig = load_rig(tmp_path / "rig.toml")
    doc = loop_margins(rig, "pid", "bench", {"kp": 331.0, "ki": 0.0, "kd": 0.0}, steps=4,
                       observer_hz=300.0)
    gain, delay, lin = doc["measured"]["gain_db"], doc["measured"]["delay_ms"], doc["linear"]
    assert lin["closed_loop_stable"] and gain["bounded"] and delay["bounded"]
    assert gain["lo"] - 1.0 <= lin["gain_db"] <= gain["hi"] + 1.0
    assert abs(delay["value"] - lin["delay_ms"]) <= 2.5


def test_cli_refuses_a_gain_set_that_does_not_exist(capsys):
    assert main(["margins", "--gains", "no-such-set"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rig: error: --gains:")


def test_cli_refuses_a_rig_without_an_emulator(tmp_path, capsys):
    (tmp_path / "can.toml").write_text('name = "can"\n[bus]\ninterface = "socketcan"\n')
    assert main(["margins", "--rig", str(tmp_path / "can.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "emulated rig" in err[0]


def test_the_linear_loop_has_the_valve_inverse_of_a_model_with_a_valve():
    # The bench model (100 Hz valve) gives the sliding-mode laws a valve inverse: four more
    # host states, and the phase it gives back shows in the linear margins as in the stack's.
    bench = load_plant("bench")
    ideal = dataclasses.replace(bench, valve_bw_hz=0.0)
    plant = dataclasses.replace(bench, coulomb=0.0)  # linearised without friction, as the stack
    host = {name: host_model("absmc", model, "tuned", gains, 40.0, T)
            for name, model, gains in (("inverse", bench, {"valve_inverse": 1}),
                                       ("none", ideal, None))}
    assert host["inverse"].nstates == host["none"].nstates + 4
    margins = {name: linear_loop(plant_model(plant, T, 0.0003 + bench.delay_s), h)
               for name, h in host.items()}
    assert margins["inverse"].closed_loop_stable
    assert margins["inverse"].gain_db > margins["none"].gain_db + 3.0


def test_a_signal_during_a_probe_ends_the_search_and_is_no_limit_cycle():
    # The run a probe makes stops safely on SIGINT; read as an ended probe it was a limit
    # cycle (rig tune then saved the shipped set as unstable, and went on). The signal is
    # taken as `rig` takes it: cli._interrupt, with main()'s unraisable hook, so that one
    # landing in a garbage-collector callback (hypothesis installs one in this process) is
    # taken again rather than dropped (the test raised Interrupted there itself, and lost it).
    import signal
    import sys
    from functools import partial

    from rig import cli
    from rig.errors import Interrupted
    from rig.margins.probe import Loop, probe

    rig = load_rig(None)
    loop = Loop(rig, load_plant("bench"), "absmc", "bench", duration_s=20.0)  # outlasts 0.3 s
    handlers = (signal.signal(signal.SIGINT, cli._interrupt),
                signal.signal(signal.SIGALRM, lambda *_: signal.raise_signal(signal.SIGINT)),
                sys.unraisablehook)
    sys.unraisablehook = partial(cli._unraisable, handlers[2])
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.3)  # during the probe's run
        with pytest.raises(Interrupted):
            probe(loop)
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0.0)
        signal.signal(signal.SIGINT, handlers[0])
        signal.signal(signal.SIGALRM, handlers[1])
        sys.unraisablehook = handlers[2]


def test_a_set_only_the_plants_friction_holds_still_fails_the_tuners_check():
    # A stiff PID on the bench plant: quiet as it is, a limit cycle once the plant's 100 N of
    # Coulomb friction is gone (the energy friction takes per swing grows with the amplitude,
    # the loop's with its square: small swings die only while friction is there).
    from rig.margins.measure import is_unstable, limit_cycle_detector, passes
    from rig.margins.probe import Loop, emulator_plant, probe

    rig = load_rig(None)
    bench = emulator_plant(rig)
    assert bench.coulomb > 0.0
    loop = Loop(rig, bench, "pid", "bench", {"kp": 437.0, "ki": 4.17, "kd": 6.0})
    detector = limit_cycle_detector(rig)
    assert not is_unstable(probe(loop), detector)
    frictionless = dataclasses.replace(loop, plant=dataclasses.replace(bench, coulomb=0.0))
    assert is_unstable(probe(frictionless), detector)
    # at 0 dB and 0 ms the other probes are the loop as it is: the friction probe decides
    assert not passes(loop, detector, 0.0, 0.0)
    assert passes(dataclasses.replace(loop, gains={"kp": 437.0, "ki": 4.17, "kd": 8.85}),
                  detector, 0.0, 0.0)
    # rig margins says so beside the margins (the linear loop has no friction to lean on)
    doc = loop_margins(rig, "pid", "bench", loop.gains, steps=1)
    assert doc["measured"]["stable_without_friction"] is False
    assert doc["measured"]["gain_db"]["unstable_as_is"] is False


def test_a_probe_passed_at_the_goal_is_not_a_margin_of_the_goal():
    """Near the boundary the probes' verdict is not monotone in the gain: the bench ABSMC on
    its own plant is stable at +4.5 and +6 dB and limit-cycles at +5.25 dB (a burst after the
    probe's step that the plant's friction sets off; without it all three are quiet), so the
    tuner's last check probes inside the goal (`holds_at`). With 30 % more mass the same set
    is stable as it is and limit-cycles at +6 dB (the draw of tests/test_tune.py)."""
    from rig.margins.measure import (
        holds_at,
        holds_goals,
        is_unstable,
        limit_cycle_detector,
        passes,
    )
    from rig.margins.probe import Loop, emulator_plant, probe

    rig = load_rig(None)
    bench = emulator_plant(rig)
    loop = Loop(rig, bench, "absmc", "bench")
    detector = limit_cycle_detector(rig)
    verdicts = [is_unstable(probe(loop, gain=10.0 ** (db / 20.0)), detector)
                for db in (4.5, 5.25, 6.0)]
    assert verdicts == [False, True, False]
    assert passes(loop, detector, 6.0, 1e-3)
    assert not holds_at(loop, detector, 7.0, 1e-3, (0.75,))  # 5.25 dB
    frictionless = dataclasses.replace(loop, plant=dataclasses.replace(bench, coulomb=0.0))
    assert not is_unstable(probe(frictionless, gain=10.0 ** (5.25 / 20.0)), detector)
    heavy = dataclasses.replace(loop, plant=dataclasses.replace(bench, m=1.3 * bench.m))
    assert not is_unstable(probe(heavy), detector)
    assert is_unstable(probe(heavy, gain=10.0 ** (6.0 / 20.0)), detector)  # the goal's probe
    assert not passes(heavy, detector, 6.0, 1e-3)
    # the tuner's check of its best (and identify_tune's of a tuned set on the true plant)
    probes: list[dict] = []

    def counted(*args, **kwargs):
        probes.append(kwargs)
        return probe(*args, **kwargs)

    assert holds_goals(loop, detector, 6.0, 1e-3, run=counted)
    assert len(probes) == 6  # the 4 of `passes`, then 3/4 of the gain and of the delay goal
    del probes[:]
    assert holds_goals(heavy, detector, 6.0, 1e-3, passed=True, run=counted)  # inside: holds
    assert len(probes) == 2  # `passes` already made by the caller: not again
    assert not holds_goals(heavy, detector, 6.0, 1e-3)


def test_a_loop_unstable_inside_the_boundary_layer_runs_a_limit_cycle_the_probes_miss(
        tmp_path, capsys):
    """The linear check and the stack agree on what the probes cannot see: the linearised loop
    is unstable, and on a noise-free sensor the stack's valve command keeps oscillating at the
    linear crossover (measured 90 Hz against 85) at 5× or more the amplitude of the same law
    with its layer twice as wide (whose loop is stable), while the piston's limit-cycle test
    passes both. Tolerance: the crossover within 15 %."""
    import numpy as np

    from rig.margins import dead_time_s
    from rig.margins.linear import linear_margins, small_signal_stable
    from rig.margins.measure import is_unstable, limit_cycle_detector
    from rig.margins.probe import Loop, probe
    from test_boundary_layer_support import SMC, SMC_WIDER_LAYER, fourth_plant, fourth_rig

    rig, _ = fourth_rig(tmp_path, "margins-boundary-layer")
    plant, dead = fourth_plant(), dead_time_s(rig)
    quiet = dataclasses.replace(rig, emulator={**rig.emulator, "position_noise_m": 0.0})
    detector = limit_cycle_detector(rig)
    peaks = {}
    for name, gains in (("narrow", SMC), ("wide", SMC_WIDER_LAYER)):
        assert small_signal_stable(plant, plant, "smc", "bench", dead, T,
                                   gains=gains) == (name == "wide")
        assert not is_unstable(probe(Loop(rig, plant, "smc", "bench", gains)), detector)
        run = probe(Loop(quiet, plant, "smc", "bench", gains))
        u = run.u[len(run.u) // 2:]  # the held second half, after the probe's step
        f = np.fft.rfftfreq(len(u), run.period_s)
        spectrum = np.where(f > 20.0, np.abs(np.fft.rfft(u - u.mean())) * 2.0 / len(u), 0.0)
        peaks[name] = (float(f[np.argmax(spectrum)]), float(spectrum.max()))
    crossover = linear_margins(plant, plant, "smc", "bench", dead, T, gains=SMC).crossover_hz
    assert abs(peaks["narrow"][0] - crossover) <= 0.15 * crossover
    assert peaks["narrow"][1] >= 5.0 * peaks["wide"][1]
    # rig margins says why its two halves disagree
    _, plant_path = fourth_rig(tmp_path, "margins-boundary-layer-cli")
    (tmp_path / "rig.toml").write_text(RIG.replace("plant.toml", str(plant_path)))
    gains = tmp_path / "gains.toml"
    gains.write_text("[smc]\n" + "".join(f"{k} = {v}\n" for k, v in SMC.items())
                     + "b0_floor = 0.05\n")
    assert main(["margins", "--rig", str(tmp_path / "rig.toml"), "--controller", "smc",
                 "--gains", str(gains), "--steps", "1"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "The linearised loop is unstable where the probes" in out
