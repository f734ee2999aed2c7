"""The two papers' simulations on the rig over CAN: rig/scenario/library/li-zhang-2010*.toml and dao-2019*.toml.

Every run here is a full rig run (plant FMU, emulated IMU and drives, the controller node on
the in-process CAN bus), checked from its record (plant.csv, controller.csv, and report.png
in the two tests that read it) as a user of `wiprig run` would. docs/papers.md has the readings behind the
scenarios and the numbers these bounds were set from; each bound says what it stands for.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rig.loop.run import run_scenario
from rig.record.reader import read_csv
from rig.record.report import (
    COMMON_PANELS,
    CONTROLLER_PANELS,
    PANEL_HEIGHT,
    distance,
    report_panels,
)
from rig.scenario import Scenario, load_scenario

PLANT = ("time", "alpha", "theta", "v", "phi_L", "phi_R", "tau_L", "tau_R", "fallen")
BAND = 0.02  # rad: the issue's tilt and heading band
LZ_C0 = np.array([1.0, 1.0, 10.0, 20.0, 10.0, 10.0])  # the paper's c(0), as in the scenario
# Dao tunings, all in the paper's structure ((35), then the H-infinity u_bar through (37)): only the
# (35) poles and the weight C of the x-alpha design change. FAST: both (35) poles at -8 rad/s and
# C = diag(0.1, 0.1, 3, 2), the fastest of a sweep (poles 3-11 rad/s, C_x 1.2-10, C_x' 0.1-3);
# ROBUST: tests/test_dao.py's retune for the mismatch cases (C = diag(0.1, 0.1, 1.2, 1)).
# PLANNED: this project's retune that rig/scenario/library/dao-2019-physical.toml ships (with its LeanPlan):
# FAST's poles and a stiffer C = diag(0.1, 0.1, 30, 10), affordable once the plan carries the lean
# and leaves the loop only the tracking error (without a plan, C_x = 10 falls). TABLE_V: the paper's
# Table V values as read, pinned as the comparison (both scenarios ship this project's retunes).
# PLAN_06: the physical scenario's plan before this project's PitchEstimator (plan_lean 0.6 rad, no
# estimate), which the shipped file now runs with plan_lean 0.75 (docs/papers.md); the figures
# measured with it stay tested. NO_ESTIMATE: the PitchEstimator off (both scenarios ship it on).
TABLE_V = ["controller.params.k1=48.41", "controller.params.k2=39.27", "controller.params.c_diag=[0.1, 0.1, 1.2, 0.1]"]
PLAN_06 = ["controller.params.plan_lean=0.6", "controller.params.estimate=false"]
NO_ESTIMATE = ["controller.params.estimate=false"]
DAO_POLES = ["controller.params.k1=76.8", "controller.params.k2=19.2"]
DAO_FAST = [*DAO_POLES, "controller.params.c_diag=[0.1, 0.1, 3.0, 2.0]"]
DAO_ROBUST = [*DAO_POLES, "controller.params.c_diag=[0.1, 0.1, 1.2, 1.0]"]
DAO_PLANNED = [*DAO_POLES, "controller.params.c_diag=[0.1, 0.1, 30.0, 10.0]"]


class Run:
    """A finished rig run's record, read back."""

    def __init__(self, folder: Path, scenario: Scenario, summary: dict) -> None:
        self.folder, self.scenario, self.summary = folder, scenario, summary
        self.plant = read_csv(folder / "plant.csv", PLANT)
        self.law = read_csv(folder / "controller.csv")
        self.t = self.plant["time"]
        ref = scenario.references_at(self.t)
        self.heading_error = np.remainder(self.plant["theta"] - ref[:, 2] + math.pi, 2 * math.pi) - math.pi
        self.position_error = distance(self.plant, scenario) - ref[:, 0]

    @property
    def fell(self) -> bool:
        return bool(np.any(self.plant["fallen"] > 0.5))

    def after(self, signal: np.ndarray, t0: float) -> np.ndarray:
        return np.abs(signal[self.t >= t0])

    def settled(self, signal: np.ndarray) -> float:
        """The time from which |signal| stays under BAND (inf if it ends outside)."""
        outside = np.flatnonzero(np.abs(signal) >= BAND)
        return (
            0.0 if not len(outside) else math.inf if outside[-1] == len(signal) - 1 else float(self.t[outside[-1] + 1])
        )


def rig_run(tmp_path: Path, name: str, *overrides: str, folder: str = "run", report: bool = False) -> Run:
    """One run's record; report.png only when `report` (drawing it is most of a short run's time)."""
    scenario = load_scenario(name, ["rig.telemetry=false", *overrides])
    result = run_scenario(scenario, out=tmp_path / folder, report=report)
    assert result.completed, result.summary.get("error")
    return Run(result.folder, scenario, result.summary)


def assert_report(run: Run, law: str) -> None:
    """report.png holds the common panels and the law's, as its text chunks name them."""
    expected = [*COMMON_PANELS, *(p.name for p in CONTROLLER_PANELS[law])]
    assert report_panels(run.folder / "report.png") == (law, expected)
    png = (run.folder / "report.png").read_bytes()
    height = int.from_bytes(png[20:24], "big")  # IHDR: the image's pixel height
    assert height == round(PANEL_HEIGHT * len(expected) * 100)


# -- Li & Zhang 2010, section 6 -----------------------------------------------------------------


def lz_demand(run: Run) -> np.ndarray:
    """What the law asked of each wheel before the drives' clip: W (u1 + u2), W = inv([[1, 1], [-b, b]] / r)."""
    r, b = run.scenario.plant.r_wheel, 0.5 * run.scenario.plant.track
    U = np.column_stack([run.law["u1_tilt"] + run.law["u2_tilt"], run.law["u1_yaw"] + run.law["u2_yaw"]])
    W = np.linalg.inv(np.array([[1.0, 1.0], [-b, b]]) / r)
    return np.abs(U @ W.T)


def assert_li_zhang_tracks(run: Run, t_end: float) -> None:
    limit = run.scenario.drives.current_limit * run.scenario.drives.torque_constant
    assert not run.fell
    assert run.after(run.heading_error, 5.0).max() < BAND, "heading not within 0.02 rad of 0.05 t after 5 s"
    assert run.after(run.plant["alpha"], 2.0).max() < 0.05, "tilt not within 0.05 rad after 2 s"
    c = np.column_stack([run.law[f"c{i}"] for i in range(1, 7)])
    assert np.all(np.isfinite(c)) and np.all(c > 0.0) and np.all(c <= LZ_C0 + 1e-9), (
        "adaptive parameters left [0, c(0)]"
    )
    late = c[run.law["time"] >= t_end - 5.0]
    assert np.all(late[-1] - late[0] < 0.1 * LZ_C0), "adaptive parameters drifting"
    # the drives clip at the limit; what the law asks must stay inside it but for the rare peak of
    # the 5 % heading noise (it grows with the heading: 0.05 rad at 1 rad)
    demand = lz_demand(run)[run.law["time"] >= 0.5].max(axis=1)
    assert np.mean(demand > limit) < 2e-3 and np.percentile(demand, 99) < 0.5 * limit
    assert max(np.abs(run.plant["tau_L"]).max(), np.abs(run.plant["tau_R"]).max()) <= limit + 1e-6


@pytest.mark.parametrize(
    "name, profile", [("li-zhang-2010", "odrive"), ("li-zhang-2010-physical", "odrive"), ("li-zhang-2010", "cia402")]
)
def test_li_zhang_paper_scenario(tmp_path: Path, name: str, profile: str) -> None:
    """Section 6 with 5 % noise and the paper's sin t / cos t disturbances, 20 s as the paper's
    figures; on CiA 402 drives too (their 20 N m: 2000 per mille of a 10 N m rated torque)."""
    run = rig_run(tmp_path, name, f"drives.profile={profile}", report=True)
    assert run.scenario.imu.noise_ratio == 0.05 and len(run.scenario.disturbance) == 5
    assert_li_zhang_tracks(run, 20.0)
    assert abs(run.heading_error[0]) == pytest.approx(0.2, abs=1e-9), (
        "the paper's 0.2 rad start (reference.theta_0 = 0)"
    )
    assert_report(run, "li_zhang")


def test_li_zhang_force_loop_is_projected_out(tmp_path: Path) -> None:
    """(54)'s tau_b enters u = tau_a - J^T tau_b, and R^T J^T = 0 takes it out of the wheel torques:
    a force set-point 60 N lower and no force gain leave every torque the drives got bitwise equal."""
    runs = [
        rig_run(tmp_path, "li-zhang-2010", "rig.duration=3.0", *extra, folder=f"run{i}")
        for i, extra in enumerate([(), ("controller.params.lambda_d=-50.0", "controller.params.Kf=0.0")])
    ]
    torques = [read_text_columns(r.folder / "plant.csv", ("tau_L", "tau_R")) for r in runs]
    assert torques[0] == torques[1] and len(torques[0]) == 3001
    tau_b = [r.law["tau_b"] for r in runs]
    change = np.abs(tau_b[0] - tau_b[1])
    assert change.min() > 10.0 and np.median(change) > 50.0, "the force term did change, at every sample"


def read_text_columns(path: Path, columns: tuple[str, ...]) -> list[tuple[str, ...]]:
    """The columns' cells as written (repr of the float): equal text is equal bits."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    idx = [header.index(c) for c in columns]
    return [tuple(cells[i] for i in idx) for cells in (line.split(",") for line in lines[1:])]


# the law's model 20 % off the plant's body mass and pitch inertia, each way
LZ_MISMATCH = {
    "m+20%,I+20%": (12.0, 1.2),
    "m-20%,I-20%": (8.0, 0.8),
    "m+20%,I-20%": (12.0, 0.8),
    "m-20%,I+20%": (8.0, 1.2),
}


@pytest.mark.parametrize("name", ["li-zhang-2010", "li-zhang-2010-physical"])
@pytest.mark.parametrize("case", LZ_MISMATCH)
def test_li_zhang_under_model_mismatch(tmp_path: Path, name: str, case: str) -> None:
    m, inertia = LZ_MISMATCH[case]
    run = rig_run(
        tmp_path, name, "rig.duration=10.0", f"controller.params.model={{m_body = {m}, I_body_pitch = {inertia}}}"
    )
    assert_li_zhang_tracks(run, 10.0)


# -- Dao et al. 2019, section IV ----------------------------------------------------------------


def assert_dao_recovers(run: Run, t_tilt: float, t_heading: float = 5.0, t_position: float = 10.0) -> None:
    assert not run.fell
    assert run.after(run.heading_error, t_heading).max() < BAND, f"heading not within 0.02 rad after {t_heading} s"
    assert run.after(run.plant["alpha"], t_tilt).max() < BAND, f"tilt not within 0.02 rad after {t_tilt} s"
    assert run.after(run.position_error, t_position).max() < 0.05, f"position not within 0.05 m after {t_position} s"


# Table V's tuning settles the tilt at 6.55 s (idealised) on the rig: the recovery from 0.8 rad
# throws the robot 9 m forward, and taking that back costs lean. FAST settles at 3.80 s idealised,
# inside the issue's 5 s. Physically every m/s^2 of acceleration needs 0.9 rad of lean, and without
# a plan the tilt settled at 7.06 s (Table V) and 5.50 s (FAST); the physical scenario's LeanPlan
# takes that to 6.51 s and 4.81 s (plan_lean 0.6), PLANNED with it to 4.49 s. The scenario ships
# PLANNED with plan_lean 0.75 and the PitchEstimator: 4.11 s (test_dao_physical_meets_the_issues_5_s).
# Table V stays as the comparison. dao-2019 ships FAST with the estimator: 3.93 s.
# On CiA 402 drives the scenario's 1000 N m a wheel is 2000 per mille of a 500 N m rated torque
# (a step of 0.5 N m): tilt settled at 3.70 s (3.93 s on ODrive: the TPDOs come at the SYNC, no lag).
CIA402_DAO = ("drives.profile=cia402", "drives.cia402.rated_torque=500.0")
DAO_CASES = {
    "table-v-idealised": ("dao-2019", (*TABLE_V, *NO_ESTIMATE), 7.0),
    "shipped-idealised": ("dao-2019", (), 4.5),
    "shipped-idealised-cia402": ("dao-2019", CIA402_DAO, 4.5),
    "table-v-physical": ("dao-2019-physical", (*TABLE_V, *PLAN_06), 7.0),
    "planned-physical-plan-0.6": ("dao-2019-physical", PLAN_06, 5.0),
    "shipped-physical": ("dao-2019-physical", (), 4.5),
    "fast-idealised": ("dao-2019", (*DAO_FAST, *NO_ESTIMATE), 4.5),
    "fast-physical": ("dao-2019-physical", (*DAO_FAST, *PLAN_06), 5.0),
}


@pytest.mark.parametrize("case", DAO_CASES)
def test_dao_paper_scenario(tmp_path: Path, case: str) -> None:
    """Table IV's start (0.5 rad heading, 0.8 rad tilt at 0.2 rad/s, 1.5 m from the goal): heading in
    5 s and position in 10 s as asked; the tilt in the time stated per tuning above."""
    name, overrides, t_tilt = DAO_CASES[case]
    run = rig_run(tmp_path, name, "rig.duration=12.0", *overrides, report=True)
    # the references start at theta_d = 0 and s_d = -1.3 m (reference.theta_0, reference.s_0)
    assert run.position_error[0] == pytest.approx(1.5, abs=1e-3) and run.heading_error[0] == pytest.approx(
        0.5, abs=1e-3
    )
    assert_dao_recovers(run, t_tilt)
    assert run.after(run.plant["alpha"], t_tilt - 1.0).max() > BAND, "settles a second earlier: tighten the bound"
    assert_report(run, "dao")


def test_dao_physical_meets_the_issues_5_s(tmp_path: Path) -> None:
    """The issue's figures on the physical plant as `wiprig run dao-2019-physical` runs it (PLANNED,
    its LeanPlan at 0.75 rad and the PitchEstimator: tilt settled at 4.11 s, heading 1.77 s,
    position at 3.98 s): the plan ran, from the switch, and held the lean it promised (0.75 rad) to
    within the tracking error, after the 0.8 rad start; the estimate is the plant's to 3 % (m 1.46 kg,
    2.4 % low; replayed on plant truth the estimator is exact, so that is the measured signals')."""
    run = rig_run(tmp_path, "dao-2019-physical", "rig.duration=12.0")
    params = run.scenario.controller.params
    assert (params["k1"], params["k2"], list(params["c_diag"]), params["plan"]) == (
        76.8,
        19.2,
        [0.1, 0.1, 30.0, 10.0],
        True,
    )
    assert (params["plan_lean"], params["estimate"]) == (0.75, True)
    assert_dao_recovers(run, t_tilt=4.5, t_heading=2.0, t_position=4.5)
    assert run.law["m_model"][-1] == pytest.approx(1.5, rel=0.03) and run.law["J_a_model"][-1] == pytest.approx(
        2.16, rel=0.03
    )
    switch = float(run.law["switch_time"][np.isfinite(run.law["switch_time"])][0])
    planned = np.isfinite(run.law["plan_T"])
    assert planned.any() and run.law["time"][planned][0] >= switch
    assert run.after(run.plant["alpha"], switch + 0.02).max() < 0.8, "leaned past the plan's bound"


def test_dao_physical_within_the_rigs_20_Nm_drives(tmp_path: Path) -> None:
    """On the physical plant the motors push the 1.5 kg pendulum directly: the rig's own drives suffice."""
    run = rig_run(
        tmp_path,
        "dao-2019-physical",
        "rig.duration=12.0",
        "drives.current_limit=40.0",
        "controller.params.torque_limit=20.0",
    )
    assert max(np.abs(run.plant["tau_L"]).max(), np.abs(run.plant["tau_R"]).max()) <= 20.0 + 1e-6
    assert_dao_recovers(run, t_tilt=5.0)  # as shipped: 4.76 s (Table V: 6.55 s; 7.09 s before the LeanPlan)


def switch_torque_rate(run: Run) -> tuple[float, float]:
    """Largest |d tau_L/dt| [N m/s] from plant.csv within 20 ms of the switch, and over the rest
    after the first 20 ms (the drives' start from 0 at t = 0 is no switch)."""
    switch = float(run.law["switch_time"][np.isfinite(run.law["switch_time"])][0])
    t, tau = run.t, run.plant["tau_L"]
    rate = np.abs(np.diff(tau) / np.diff(t))
    near = np.abs(t[1:] - switch) <= 0.02
    return float(rate[near].max()), float(rate[~near & (t[1:] > 0.02)].max())


# max |d tau_L/dt| at the switch [N m/s]: measured 54 000 (backstepping) against 137 000 (naive)
# idealised, 7 600 against 19 400 physical
SWITCH_RATE_BOUND = {"dao-2019": 80_000.0, "dao-2019-physical": 11_000.0}


@pytest.mark.parametrize("name", ["dao-2019", "dao-2019-physical"])
def test_dao_backstepping_takes_the_jump_out_of_the_switch(tmp_path: Path, name: str) -> None:
    """(36)-(37) against the naive switch from (35) straight to u_bar, on the torque the drives
    gave; the paper's law, so without the physical scenario's LeanPlan (see the next test)."""
    paper_law = (
        "rig.duration=2.0",
        *TABLE_V,
        *PLAN_06,
        "controller.params.plan=false",
    )  # PLANNED falls without its plan
    naive_run = rig_run(tmp_path, name, *paper_law, "controller.params.backstepping=false", folder="naive")
    naive, naive_elsewhere = switch_torque_rate(naive_run)
    paper, _ = switch_torque_rate(rig_run(tmp_path, name, *paper_law, folder="paper"))
    assert paper < SWITCH_RATE_BOUND[name] < naive, f"backstepping {paper:.0f} N m/s, naive {naive:.0f} N m/s"
    assert naive > naive_elsewhere, "the naive switch makes the run's largest torque step"


@pytest.mark.parametrize("backstepping", [True, False])
def test_dao_plan_starts_on_the_state_so_no_switch_jumps(tmp_path: Path, backstepping: bool) -> None:
    """The LeanPlan starts with no tracking error and x_d'' equal to (35)'s u, so u_bar = u at the
    switch: the torque rate there stays under the rest of the run's, even for the naive switch
    (Table V's gains: measured 1 510 and 1 520 N m/s against 3 800 elsewhere; 7 600 and 19 400
    without the plan). As shipped (PLANNED, whose switch comes at 0.37 s, the estimate adopted
    there), 2 770 and 3 350 N m/s against 3 560 and 10 070 elsewhere: under the run's largest."""
    bs = f"controller.params.backstepping={str(backstepping).lower()}"
    run = rig_run(tmp_path, "dao-2019-physical", "rig.duration=2.0", *TABLE_V, *PLAN_06, bs, folder="table-v")
    at_switch, elsewhere = switch_torque_rate(run)
    assert at_switch < 0.5 * elsewhere, f"{at_switch:.0f} N m/s at the switch, {elsewhere:.0f} elsewhere"
    at_switch, elsewhere = switch_torque_rate(
        rig_run(tmp_path, "dao-2019-physical", "rig.duration=2.0", bs, folder="shipped")
    )
    bound = 3_000.0 if backstepping else 3_600.0  # 2 770 and 3 350 measured
    assert at_switch < min(bound, 0.85 * elsewhere), f"{at_switch:.0f} N m/s at the switch, {elsewhere:.0f} elsewhere"


def dao_mismatch(f_m: float, f_J: float) -> list[str]:
    """Plant body mass f_m and pitch inertia about the axle f_J times what the law's model holds
    (controller.params.model: the scenario's nominal 1.5 kg point mass, or the inertia that makes
    the ratio possible, since a point mass cannot be 20 % short of inertia)."""
    m0, l2 = 1.5, 1.2**2
    I_model = max(0.0, f_m * m0 * l2 / f_J - m0 * l2)
    I_plant = f_J * (I_model + m0 * l2) - f_m * m0 * l2
    return [
        f"plant.m_body={f_m * m0}",
        f"plant.I_body_pitch={I_plant}",
        f"controller.params.model={{m_body = {m0}, I_body_pitch = {I_model}}}",
    ]


# per plant: the tuning and the tilt bound its worst case meets, the issue's 5 s or tighter. With
# this project's PitchEstimator the law adopts the estimated body at the switch. Idealised, as
# shipped (FAST with the estimator, no plan): tilt settled at 3.82-3.96 s, position 2.97-4.19 s (before: ROBUST
# without it 5.63-6.33 s; FAST without it falls at f_m 0.8, f_J 1.2). Physical, as shipped (PLANNED,
# plan_lean 0.75, the estimator): tilt 4.26-4.89 s, position 3.85-4.38 s (before: PLANNED with
# plan_lean 0.6 and no estimate 5.56-7.01 s; the plan's lean was the model's, 22 % short for a 20 %
# lighter pendulum).
DAO_MISMATCH = {"dao-2019": ((), 4.5), "dao-2019-physical": ((), 5.0)}


@pytest.mark.parametrize("name", ["dao-2019", "dao-2019-physical"])
@pytest.mark.parametrize("f_m, f_J", [(0.8, 0.8), (1.2, 1.2), (0.8, 1.2), (1.2, 0.8)])
def test_dao_under_mismatch(tmp_path: Path, name: str, f_m: float, f_J: float) -> None:
    """Body mass and pitch inertia 20 % off the law's model, each way: no fall, no near-fall,
    heading in 5 s, position in 10 s as asked (5 s measured); the tilt in DAO_MISMATCH's time, the
    issue's 5 s or less; the estimate within 6 % of the plant's (J_a / m on the idealised plant)."""
    tuning, t_tilt = DAO_MISMATCH[name]
    run = rig_run(tmp_path, name, "rig.duration=12.0", *tuning, *dao_mismatch(f_m, f_J))
    assert_dao_recovers(run, t_tilt=t_tilt, t_position=10.0)
    assert np.max(np.abs(run.plant["alpha"])) < 0.85, "no lean past the 0.8 rad start"
    m, J_a = run.scenario.plant.m_body, run.scenario.plant.I_body_pitch + run.scenario.plant.m_body * 1.2**2
    m_hat, J_hat = run.law["m_model"][-1], run.law["J_a_model"][-1]
    if run.scenario.plant.reaction_torque:
        assert m_hat == pytest.approx(m, rel=0.06) and J_hat == pytest.approx(J_a, rel=0.02)
    else:
        assert J_hat / m_hat == pytest.approx(J_a / m, rel=0.06)
