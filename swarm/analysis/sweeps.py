"""The sweeps of `swarm study`: for each kind a builder of its cases (swarm.analysis.cases.Case, one per
setting) and the settings it sweeps.

The paper's sweeps (the first four) fly the paper's controller, motor speeds at 48 Hz:
- horizon (Table I, Fig. 8): H = 1, 5, 10, 20, 50 on `hover`;
- weights (Figs. 6-7): q_position = 15, 50, 150, 500 at r_input = 10, and r_input = 1, 10, 100, 1000 at
  q_position = 150, on `hover`;
- penalty (Fig. 11): slack_weight = 1e1 … 1e6 on `crossing-soft`;
- constraints (Fig. 10): hard, soft and none on the head-on crossing;
- interface: motor commands at 48 Hz against attitude setpoints at 48, 24 and 12 Hz, each on `swap4`
  in realtime with 0, 20 and 50 ms of delay on the states and plans every agent hears (and the
  quick version 0 and 50 ms); CPU per tick is measured as `swarm bench swarm` does;
- controllers (Fig. 9): the output MPC with and without its disturbance observer vs the regular MPC
  without and with its terminal set, on `hover` and `track`, as modelled and 20 % heavier;
- downwash: a drone passing 0.25 and 0.4 m under a hovering one, with the wake model on (predicted or
  not) and off; its worst dip and rise are derived from its run (DERIVED).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm.analysis.cases import Case
from swarm.core.choices import Clock, ConstraintMode, ControlInterface, FaultKind, FaultLink, MpcController
from swarm.core.scenario import load_scenario

# swarm.analysis.report (matplotlib) and swarm.core.vehicle (scipy) are imported on use: the CLI's parser
# imports BUILDERS for its choices, and `swarm --help` should not wait for them

# ---------------------------------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------------------------------

HORIZONS = (1, 5, 10, 20, 50)
HORIZONS_QUICK = (1, 5, 20)
# the paper's Table I, per horizon: (computation time, state error)
PAPER_TABLE_I = {1: (9.31, 123.9), 5: (13.8, 114.2), 10: (20.8, 88.1), 20: (31.1, 64.6), 50: (67.2, 52.3)}
Q_POSITIONS = (15.0, 50.0, 150.0, 500.0)
R_INPUTS = (1.0, 10.0, 100.0, 1000.0)
Q_POSITIONS_QUICK = (15.0, 500.0)
R_INPUTS_QUICK = (1.0, 1000.0)
Q_FIXED, R_FIXED = 150.0, 10.0
SLACK_WEIGHTS = (1e1, 1e2, 1e3, 1e4, 1e5, 1e6)
SLACK_WEIGHTS_QUICK = (1e1, 1e5)
CONSTRAINT_MODES = (ConstraintMode.HARD, ConstraintMode.SOFT, ConstraintMode.NONE)  # the sweep's order
INTERFACES = ((ControlInterface.MOTORS, 48), (ControlInterface.ATTITUDE, 48), (ControlInterface.ATTITUDE, 24),
              (ControlInterface.ATTITUDE, 12))
LINK_DELAYS_MS = (0.0, 20.0, 50.0)
LINK_DELAYS_MS_QUICK = (0.0, 50.0)
HOVER_QUICK_DURATION_S = 3.0
CROSSING_QUICK_DURATION_S = 6.0


@dataclass
class Study:
    """A sweep: its cases and how to present them."""

    kind: str
    scenario: str
    duration_s: float | None
    param_columns: tuple[str, ...]
    cases: list[Case] = field(default_factory=list)
    clock: Clock = Clock.LOCKSTEP
    derived_columns: tuple[str, ...] = ()  # columns DERIVED[kind] adds from each run's directory


# ---------------------------------------------------------------------------------------------------
# Building the sweeps
# ---------------------------------------------------------------------------------------------------


# The paper's sweeps fly the paper's controller: motor speeds at 48 Hz (the run default is attitude
# setpoints at 24 Hz).
PAPER_FLIGHT = {"interface": ControlInterface.MOTORS, "control_hz": 48}
# ... and every sweep but the downwash study the paper's plant: no aerodynamics (gym-pybullet-drones'
# plain PyBullet physics; the run default has ground effect, drag and wakes). The figures of docs/paper.md are
# flown so.
STUDY_PLANT = {"aero": False}


def _case(study: Study, out_dir: Path, label: str, params: dict, scenario: str | None = None, **overrides) -> None:
    """scenario: this case's, when not the study's."""
    flight = PAPER_FLIGHT if study.kind != "interface" else {}
    study.cases.append(Case(label, params, scenario or study.scenario,
                            {"duration_s": study.duration_s, **STUDY_PLANT, **flight, **overrides},
                            str(out_dir / "runs" / label)))


def horizon_study(out_dir: Path, quick: bool) -> Study:
    """Table I / Fig. 8: the prediction horizon on the single-drone step."""
    study = Study("horizon", "hover", HOVER_QUICK_DURATION_S if quick else None, ("horizon",))
    for horizon in HORIZONS_QUICK if quick else HORIZONS:
        _case(study, out_dir, f"H={horizon}", {"horizon": horizon}, horizon=horizon)
    return study


def weights_study(out_dir: Path, quick: bool) -> Study:
    """Figs. 6-7: q_position at fixed r_input, then r_input at fixed q_position (the shared point once)."""
    study = Study("weights", "hover", HOVER_QUICK_DURATION_S + 1.0 if quick else None,
                  ("sweep", "q_position", "r_input"))
    seen = set()
    for sweep, settings in (("q", [(q, R_FIXED) for q in (Q_POSITIONS_QUICK if quick else Q_POSITIONS)]),
                            ("r", [(Q_FIXED, r) for r in (R_INPUTS_QUICK if quick else R_INPUTS)])):
        for q, r in settings:
            label = f"q={q:g},r={r:g}"
            if label in seen:
                continue
            seen.add(label)
            _case(study, out_dir, label, {"sweep": sweep, "q_position": q, "r_input": r}, q_position=q, r_input=r)
    return study


def penalty_study(out_dir: Path, quick: bool) -> Study:
    """Fig. 11: the slack weight of the soft collision constraints on the head-on crossing."""
    study = Study("penalty", "crossing-soft", CROSSING_QUICK_DURATION_S if quick else None, ("slack_weight",))
    for weight in SLACK_WEIGHTS_QUICK if quick else SLACK_WEIGHTS:
        _case(study, out_dir, f"w={weight:.0e}", {"slack_weight": weight}, slack_weight=weight, constraints="soft")
    return study


def constraints_study(out_dir: Path, quick: bool) -> Study:
    """Fig. 10: hard vs soft vs no collision constraints on the head-on crossing."""
    study = Study("constraints", "crossing-soft", CROSSING_QUICK_DURATION_S if quick else None, ("constraints",))
    for mode in CONSTRAINT_MODES:
        _case(study, out_dir, mode, {"constraints": mode}, constraints=mode)
    return study


def interface_study(out_dir: Path, quick: bool) -> Study:
    """Motor commands vs attitude setpoints at several rates, realtime, under link delay."""
    study = Study("interface", "swap4", None, ("interface", "control_hz", "delay_ms"), clock=Clock.REALTIME)
    for interface, control_hz in INTERFACES:
        for delay_ms in LINK_DELAYS_MS_QUICK if quick else LINK_DELAYS_MS:
            faults = [{"at_s": 0.0, "kind": FaultKind.DELAY, "key": link, "delay_ms": delay_ms}
                      for link in (FaultLink.STATES, FaultLink.PLANS)] if delay_ms else []
            _case(study, out_dir, f"{interface}@{control_hz},{delay_ms:g}ms",
                  {"interface": str(interface), "control_hz": control_hz, "delay_ms": delay_ms},
                  interface=interface, control_hz=control_hz, clock=Clock.REALTIME, faults=faults)
    return study


@dataclass(frozen=True)
class ControllerSetting:
    """One controller of the Fig. 9 comparison, as scenario keys."""

    name: str
    controller: MpcController
    observer: bool = True  # the output MPC's disturbance observer (the regular MPC has none)
    terminal_set: bool = False
    horizon: int | None = None  # None: the scenario's
    interface: ControlInterface = ControlInterface.MOTORS  # the paper's: motor speeds at 48 Hz
    control_hz: int = 48


# Fig. 9: the controllers, as designed and with the drone 20 % heavier than their model. The regular MPC
# with its terminal set needs a horizon that reaches the set from the start (scenario `regular`).
CONTROLLERS = (ControllerSetting("output", MpcController.OUTPUT),
               ControllerSetting("output, no observer", MpcController.OUTPUT, observer=False),
               ControllerSetting("regular", MpcController.REGULAR),
               ControllerSetting("regular+terminal set", MpcController.REGULAR, terminal_set=True, horizon=40),
               # the output MPC as `swarm up` flies it: setpoints to each drone's attitude loop
               ControllerSetting("output, attitude@24", MpcController.OUTPUT, interface=ControlInterface.ATTITUDE,
                                 control_hz=24))
MASS_ERRORS = (0.0, 0.2)
# the paper's step, and a long path (where the output MPC's reference and the regular MPC's fixed target
# differ most); --quick flies the step only
CONTROLLER_SCENARIOS = ("hover", "track")


def controllers_study(out_dir: Path, quick: bool) -> Study:
    """Fig. 9: the output MPC with and without its disturbance observer vs the regular MPC without and
    with its terminal set, on the single-drone step and a long path; each as modelled and with a 20 %
    mass error."""
    from swarm.core.vehicle import CF2X

    study = Study("controllers", "hover", HOVER_QUICK_DURATION_S + 1.0 if quick else None,
                  ("scenario", "controller", "mass_error"))
    for scenario_name in CONTROLLER_SCENARIOS[:1] if quick else CONTROLLER_SCENARIOS:
        spec = load_scenario(scenario_name).drones[0]
        for setting in CONTROLLERS:
            for mass_error in MASS_ERRORS:
                drone = {"id": spec.id, "start": list(spec.start), "goal": list(spec.goal),
                         "mass_kg": round(CF2X.mass_kg * (1.0 + mass_error), 6)}
                name = setting.name.replace("+", "-").replace(", ", "-").replace(" ", "-")
                _case(study, out_dir, f"{scenario_name},{name},mass{round(100 * mass_error):+d}pct",
                      {"scenario": scenario_name, "controller": setting.name, "mass_error": mass_error},
                      scenario=scenario_name, controller=setting.controller, observer=setting.observer,
                      terminal_set=setting.terminal_set, drones=[drone], interface=setting.interface,
                      control_hz=setting.control_hz,
                      **({"horizon": setting.horizon} if setting.horizon else {}))
    return study


# Issue 17's experiment: one drone hovers, another passes below it at 0.5 m/s; how far does the lower
# one dip? With aero off (no wake at all) as the floor. Attitude setpoints at 24 Hz, as `swarm up` flies.
DOWNWASH_DEPTHS_M = (0.25, 0.4)
DOWNWASH_HOVER_M = (0.0, 0.0, 1.5)
DOWNWASH_PASS_SPEED_MPS = 0.5
DOWNWASH_PASS_HALF_LENGTH_M = 1.5
DOWNWASH_NEAR_M = 0.6  # the dip is measured while the lower drone is this close (in x-y) under the other
# (the world's wake model, the agents' prediction of it, how hard the world's wakes push against the model
# the agents predict with): with it, without the prediction, no wake at all; then a world whose wakes push
# half as hard again as the agents expect (a turbulent wake matches no mean model), with and without
DOWNWASH_CASES = ((True, True, 1.0), (True, False, 1.0), (False, False, 1.0), (True, True, 1.5), (True, False, 1.5))
DOWNWASH_QUICK_CASES = DOWNWASH_CASES[:3]
# the planes a ball: stretched out of the wakes (the default with aero) they would keep the lower drone
# 0.30 m below, and the study is of the pass at the depth it names
DOWNWASH_VERTICAL_SCALE = 1.0


def downwash_study(out_dir: Path, quick: bool) -> Study:
    """A drone passing DOWNWASH_DEPTHS_M below a hovering one, with the wake model on and off."""
    study = Study("downwash", "crossing-soft", None, ("depth_m", "aero", "predict_wakes", "wake_strength"),
                  derived_columns=("dip_m", "rise_m", "lowest_z_m"))
    hx, hy, hz = DOWNWASH_HOVER_M
    duration_s = 2 * DOWNWASH_PASS_HALF_LENGTH_M / DOWNWASH_PASS_SPEED_MPS + 3.0
    for depth in DOWNWASH_DEPTHS_M[-1:] if quick else DOWNWASH_DEPTHS_M:
        for aero, predict, strength in DOWNWASH_QUICK_CASES if quick else DOWNWASH_CASES:
            drones = [{"id": 0, "start": [hx, hy, hz], "goal": [hx, hy, hz]},
                      {"id": 1, "start": [hx - DOWNWASH_PASS_HALF_LENGTH_M, hy, hz - depth],
                       "goal": [hx + DOWNWASH_PASS_HALF_LENGTH_M, hy, hz - depth]}]
            label = (f"depth={depth:g},aero={'on' if aero else 'off'}" + (",predicted" if predict else "")
                     + (f",wake x{strength:g}" if strength != 1.0 else ""))
            _case(study, out_dir, label, {"depth_m": depth, "aero": aero, "predict_wakes": predict,
                                          "wake_strength": strength},
                  drones=drones, aero=aero, predict_wakes=predict, wake_strength=strength,
                  max_speed_mps=DOWNWASH_PASS_SPEED_MPS,
                  duration_s=duration_s, interface=ControlInterface.ATTITUDE, control_hz=24,
                  vertical_scale=DOWNWASH_VERTICAL_SCALE)
    return study


def downwash_dips(rows: list[dict]) -> list[dict]:
    """Each row with the lower drone's worst dip below its flight level while it passes under the
    other (dip_m), its worst rise above it (rise_m: a wake made up for twice, or too early, lifts it)
    and its lowest height there."""
    from swarm.analysis import report

    out = []
    for row in rows:
        run = report.load_run(Path(row["run_dir"]))
        track = run.tracks.get(1)
        if track is None:
            out.append({**row, "dip_m": None, "rise_m": None, "lowest_z_m": None})
            continue
        level = DOWNWASH_HOVER_M[2] - row["depth_m"]
        near = np.linalg.norm(track.position_m[:, :2] - np.asarray(DOWNWASH_HOVER_M[:2]), axis=1) < DOWNWASH_NEAR_M
        lowest = float(track.position_m[near, 2].min()) if np.any(near) else None
        highest = float(track.position_m[near, 2].max()) if np.any(near) else None
        out.append({**row, "lowest_z_m": lowest, "dip_m": None if lowest is None else max(0.0, level - lowest),
                    "rise_m": None if highest is None else max(0.0, highest - level)})
    return out


# kind -> what adds the kind's derived columns to its rows (from each run's directory)
DERIVED = {"downwash": downwash_dips}


# kind -> the builder of its cases: every sweep `swarm study` flies
BUILDERS = {"horizon": horizon_study, "weights": weights_study, "penalty": penalty_study,
            "constraints": constraints_study, "interface": interface_study, "controllers": controllers_study,
            "downwash": downwash_study}
