"""The experiments (issue #8): measures, protocols, refusal of bad parameters, the reuse of one
execution across obstacle maps against re-simulating, and `gpn-hil experiment --quick`."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gpn_hil.experiments import metrics
from gpn_hil.experiments.protocols import planner_choice, raw_choice
from gpn_hil.experiments.settings import ExperimentSettings, SettingsError


def test_diversity_is_the_mean_waypoint_spread():
    flight = np.linspace([0, 0, 1], [1, 0, 0], 32)
    assert metrics.diversity(np.stack([flight, flight, flight])) == pytest.approx(0.0, abs=1e-12)
    # Two flights 0.2 m apart everywhere: the std at every waypoint is 0.1 m.
    shifted = np.stack([flight, flight + np.array([0, 0.2, 0])])
    assert metrics.diversity(shifted) == pytest.approx(0.1)
    # A flight with no data is left out, and one flight has no spread.
    assert metrics.diversity(np.stack([flight, np.full_like(flight, np.nan)])) == 0.0


def test_harmonic_mean_and_rmse():
    assert metrics.rmse(np.array([0.3, 0.4, np.inf])) == pytest.approx(np.sqrt(0.125))
    assert np.isnan(metrics.rmse(np.array([np.inf])))
    # accuracy 0.8, diversity 0.2 → 2·0.16/1.0
    assert metrics.harmonic_mean(0.2, 0.2) == pytest.approx(0.32)
    assert metrics.harmonic_mean(np.nan, 0.5) == 0.0  # nothing landed
    assert metrics.harmonic_mean(1.5, 0.5) == 0.0  # accuracy floored at 0


def test_successes_proportion_counts_targets_with_k_hits():
    hits = np.array([[1, 1, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0]], dtype=bool)  # 3 targets
    assert metrics.successes_proportion(hits, [1, 2, 3]).tolist() == pytest.approx(
        [2 / 3, 1 / 3, 0.0]
    )


def test_shared_cells_bound_what_one_blocked_cell_takes_from_a_target():
    """Target 0's three good throws all pass cell 0; target 1 has no good throw. One map
    blocks cell 0, the other cell 1 (one throw's own): only the first takes target 0's."""
    from types import SimpleNamespace

    from gpn_hil.experiments.occlusion import shared_cells

    targets = np.array([[1.0, 0.0], [2.0, 0.0]])
    touched = np.zeros((6, 4), dtype=bool)
    touched[:3, 0] = True  # target 0's throws share cell 0
    touched[[0, 1, 2], [1, 2, 3]] = True  # and each has a cell of its own
    landing = np.repeat(targets, 3, axis=0) + 0.01
    outcomes = SimpleNamespace(
        touched=touched,
        clean=np.array([True] * 3 + [False] * 3),
        errors=lambda aims: np.linalg.norm(landing - aims, axis=-1),
    )
    ctx = SimpleNamespace(settings=SimpleNamespace(throws=3), targets=targets)
    pool = SimpleNamespace(outcomes=outcomes, shape=(2, 3))
    masks = np.array([[True, False, False, False], [False, True, False, False]])
    blocked, bound = shared_cells(ctx, pool, 0.2, [masks])
    assert (blocked, bound) == (0.25, 0.25)
    # Out of τ, target 0 has no good throw either: nothing shared, nothing to bound.
    assert shared_cells(ctx, pool, 0.001, [masks]) == (0.0, 0.0)


def test_a_sampler_digest_follows_what_its_samples_run_through():
    """The same model sampled through the landing projection runs more code (the projection,
    the touchdown points) than without: its stage keys differ; loading it again changes none."""
    from gpn_hil import shipped
    from gpn_hil.experiments.context import sampler_digest
    from gpn_hil.learning.generative import load_sampler

    plain, projected = (load_sampler(shipped.FLOW, project=p) for p in (False, True))
    assert sampler_digest(plain) != sampler_digest(projected)
    assert sampler_digest(projected) == sampler_digest(load_sampler(shipped.FLOW, project=True))
    assert sampler_digest(load_sampler(shipped.GPN_FEASIBLE)) != sampler_digest(projected)


def test_planner_choice_takes_the_first_passing_by_predicted_error():
    error = np.array([[0.5, 0.1, 0.3, 0.2]])
    passes = np.array([[True, False, True, True]])
    chosen = planner_choice(error, passes, 2)
    assert chosen.tolist() == [[False, False, True, True]]  # 0.2 and 0.3 (0.1 fails)
    # One mask per map along a trailing axis.
    per_map = np.stack([passes, ~passes], axis=-1)
    chosen = planner_choice(error, per_map, 1)
    assert chosen[..., 0].tolist() == [[False, False, False, True]]
    assert chosen[..., 1].tolist() == [[False, True, False, False]]
    assert raw_choice(4, 2, (1,)).tolist() == [[True, True, False, False]]


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"ks": (1, 11)}, "k = 11 is impossible with 10 throws"),
        ({"taus": (-0.1,)}, "τ must be ≥ 0"),
        ({"occlusion_rates": (1.0,)}, "occlusion rate must be in [0 %, 100 %)"),
        ({"throws": 10, "pool": 5}, "pool (5) must be ≥ throws (10)"),
        ({"maps": 0}, "maps must be ≥ 1"),
    ],
)
def test_impossible_settings_are_refused(overrides, message):
    with pytest.raises(SettingsError) as error:
        ExperimentSettings(**overrides)
    assert message in str(error.value)


@pytest.mark.slow
@pytest.mark.parametrize(
    "arguments",
    [["2", "--k", "11"], ["2", "--tau", "-0.5"], ["2", "--occlusion", "100"]],
)
def test_cli_refuses_bad_parameters_before_any_work(tmp_path, arguments):
    out = tmp_path / "report"
    run = subprocess.run(
        [sys.executable, "-m", "gpn_hil.cli", "experiment", *arguments, "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    assert "refused before any work" in run.stderr
    assert not out.exists()


def test_cli_refuses_an_unknown_experiment(tmp_path):
    run = subprocess.run(
        [sys.executable, "-m", "gpn_hil.cli", "experiment", "5", "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2
    assert "invalid choice: '5'" in run.stderr


@pytest.mark.slow
def test_reusing_one_execution_agrees_with_re_simulating_the_map():
    """A throw executed once without obstacles fails on a map exactly when re-simulating it
    with that map's boxes makes the arm or the ball touch one (the basis of Experiment 2)."""
    from gpn_hil import shipped
    from gpn_hil.compute import EngineSpec
    from gpn_hil.experiments.context import target_grid
    from gpn_hil.experiments.execution import Executor
    from gpn_hil.motion.obstacles import OcclusionSettings, occlusion_cells, robot_keep_out
    from gpn_hil.motion.retiming import ThrowRetimer
    from gpn_hil.robot.baxter import BaxterModel
    from robot_emulator.world import BaxterEmulator

    model = BaxterModel()
    with np.load(shipped.REPERTOIRE) as data:
        policies, landing = data["policies"], data["landing"]
    low, high = robot_keep_out(model)
    targets = target_grid(landing, 3)
    area = (
        (float(targets[:, 0].min() - 0.5), float(targets[:, 0].max() + 0.5)),
        (float(targets[:, 1].min() - 0.5), float(targets[:, 1].max() + 0.5)),
    )
    settings = OcclusionSettings(0.0, area, keep_out=(tuple(low), tuple(high)))
    cells = occlusion_cells(settings)
    chosen = policies[np.random.default_rng(1).choice(len(policies), 6, replace=False)]
    with Executor(EngineSpec("local", workers=1), cells, progress=False) as executor:
        outcomes = executor.execute(chosen)
    assert outcomes.touched.any(axis=1).all()  # every flight ends in some cell it lands in
    rng = np.random.default_rng(2)
    retimer = ThrowRetimer(model)
    verdicts = []
    with BaxterEmulator(model=model) as emulator:
        for i, policy in enumerate(chosen):
            touched = np.flatnonzero(outcomes.touched[i])
            untouched = np.flatnonzero(~outcomes.touched[i])
            blocking = np.r_[rng.choice(touched, 1), rng.choice(untouched, 5, replace=False)]
            clear = rng.choice(untouched, 12, replace=False)
            throw = retimer.retime(policy)
            for mask, expected in ((blocking, True), (clear, False)):
                emulator.set_obstacles([cells[k] for k in mask])
                result = emulator.execute(throw.trajectory, throw.release_time)
                hit = any("obstacle" in c.kind for c in result.contacts)
                verdicts.append((hit, expected))
                if not expected:  # nothing touched: the very same throw
                    np.testing.assert_allclose(result.landing_point, outcomes.landing[i])
    assert all(hit == expected for hit, expected in verdicts), verdicts


@pytest.mark.slow
def test_quick_report_end_to_end_and_resumed_from_its_cache(tmp_path):
    out = tmp_path / "report"
    command = [
        sys.executable,
        "-m",
        "gpn_hil.cli",
        "experiment",
        "all",
        "--quick",
        "--no-progress",
        "--out",
        str(out),
    ]
    first = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr[-3000:]
    report = (out / "report.md").read_text()
    for title in ("Experiment 1", "Experiment 1 on the real Baxter", "Experiment 2"):
        assert f"## {title}" in report
    for title in ("Experiment 3", "Experiment 4"):
        assert f"## {title}" in report
    assert report.count("| paper's claim | this stack's result | verdict |") == 5
    results = json.loads((out / "results.json").read_text())
    experiments = results["experiments"]
    assert set(experiments) == {"1", "1r", "2", "3", "4"}
    # Fig. 2's third column: the quick grid's 4 targets thrown once through the in-process
    # emulator and once through the Baxter wire with the reality gap, the same throw to each.
    stack = experiments["1r"]["columns"]
    assert list(stack) == ["emulator", "baxter+gap"]
    assert all(column["throws"] == 4 for column in stack.values())
    assert stack["emulator"]["landed"] >= 3 and stack["emulator"]["rmse_m_median"] < 0.05
    assert stack["baxter+gap"]["same_throw_pairs"] >= 1
    for result in experiments.values():
        assert result["claims"]
        for figure in result["figures"]:
            assert (out / figure).stat().st_size > 10_000
    one = experiments["1"]["protocols"]
    assert set(one) == {"raw", "planner"}
    rmse = one["raw"]["methods"]["QD"]["per_target"]["rmse_m"]
    assert len(rmse) == 4 and all(0 <= v < 0.5 for v in rmse)  # lookup lands near its targets
    # The GPN's samples refined onto the targets are their own column, and by the forward model
    # (what the refiner aims with) they are on the target before execution.
    assert set(one["raw"]["methods"]) == {"QD", "GPN", "GPN+R", "flow", "flow+P"}
    refined = one["raw"]["methods"]["GPN+R"]["summary"]
    assert refined["landed_share"] > 0 and np.isfinite(refined["rmse_m_median"])
    # The raw GPN's feasibility behind the "why it differs" lines: shares, and the first
    # collisions by python-fcl's kinds, most common first.
    feasibility = experiments["1"]["gpn_feasibility"]
    assert 0 <= feasibility["retimed_share"] <= 1
    assert 0 <= feasibility["free_share_of_retimed"] <= 1
    kinds = feasibility["first_collisions"]
    known = {"robot-self", "robot-obstacle", "robot-floor", "ball-robot", "ball-obstacle"}
    assert set(kinds) <= known | {"ball-floor"} and all(n > 0 for n in kinds.values()), kinds
    assert list(kinds.values()) == sorted(kinds.values(), reverse=True)
    assert (feasibility["free_share_of_retimed"] == 1) == (not kinds)
    if experiments["4"]["setup"] is not None:
        oracle = experiments["4"]["oracle"]
        assert 0 <= oracle["hits"] <= oracle["executed"] <= oracle["passed_checks"]
        assert oracle["passed_checks"] <= oracle["refined_on_target"] <= oracle["starts"]
    sp = np.array(experiments["2"]["successes_proportion"]["raw"]["QD"])
    assert sp.shape == (2, 3, 3)  # occlusion rates × k × τ
    assert (sp[:, :, 0] == 0).all()  # τ = 0: nothing is ever a hit
    assert (np.diff(sp, axis=1) <= 1e-12).all()  # needing more hits never helps
    assert (sp >= 0).all() and (sp <= 1).all()
    # Rerun: every stage comes from the cache, the numbers are the same.
    second = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert second.returncode == 0, second.stderr[-3000:]
    again = json.loads((out / "results.json").read_text())["experiments"]
    for name in experiments:
        assert again[name]["claims"] == experiments[name]["claims"]
    assert again["3"]["protocols"] == experiments["3"]["protocols"]
