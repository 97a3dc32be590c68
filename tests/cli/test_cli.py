"""The `gpn-hil` console script, run as a user would."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from gpn_hil import shipped


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "gpn_hil.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_help_lists_the_commands() -> None:
    result = _run("--help")
    assert result.returncode == 0
    commands = ("throw-demo", "collect", "figure1", "train", "throw", "up", "demo", "record")
    for command in (*commands, "replay", "home", "experiment"):
        assert command in result.stdout


def test_every_command_explains_itself() -> None:
    import argparse

    from gpn_hil.cli import build_parser
    from gpn_hil.drivers.daemon import build_parser as driver_parser

    parser = build_parser()
    # argparse has no public way to reach a parser's sub-commands.
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))  # noqa: SLF001
    assert {"experiment", "home", "up", "demo", "throw"} <= set(commands.choices)
    for name, command in commands.choices.items():
        text = command.format_help()  # raises on a malformed help string
        assert text.startswith("usage: gpn-hil " + name), name
    assert "--backend {emulator,baxter,ros2_control}" in driver_parser().format_help()


def test_the_planner_refines_unless_told_not_to() -> None:
    from gpn_hil.hil.planner_daemon import build_parser as planner_parser

    assert planner_parser().parse_args([]).refine is True
    assert planner_parser().parse_args(["--no-refine"]).refine is False
    assert "--refine, --no-refine" in planner_parser().format_help()


def test_the_robust_order_is_asked_for_and_needs_refinement(capsys) -> None:
    from gpn_hil.hil.planner_daemon import build_parser as planner_parser
    from gpn_hil.hil.planner_daemon import main

    assert planner_parser().parse_args([]).robust is False
    assert planner_parser().parse_args(["--robust"]).robust is True
    # Refused before the planner loads a model or joins a bus.
    with pytest.raises(SystemExit) as refused:
        main(["--robust", "--no-refine"])
    assert refused.value.code == 2
    assert "--robust orders the refined candidates" in capsys.readouterr().err


def test_the_planner_integrates_a_flow_model_in_fewer_steps(capsys) -> None:
    from gpn_hil.hil.planner_daemon import LIVE_FLOW_STEPS, load_live_sampler, main

    assert load_live_sampler(str(shipped.FLOW)).sample_steps == LIVE_FLOW_STEPS < 16
    assert load_live_sampler(str(shipped.FLOW), 16).sample_steps == 16
    assert not hasattr(load_live_sampler(str(shipped.GPN)), "sample_steps")
    # Refused before the planner joins a bus (no endpoint is reachable from here).
    assert main(["--model", str(shipped.GPN), "--sample-steps", "4"]) == 2
    assert "sample_steps is for flow models only" in capsys.readouterr().err
    assert main(["--model", str(shipped.FLOW), "--sample-steps", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err


def test_experiments_leave_the_committed_report_alone_by_default() -> None:
    from gpn_hil.cli import build_parser

    assert build_parser().parse_args(["experiment", "1", "--quick"]).out == "out/report"
    assert build_parser().parse_args(["experiment", "1", "--out", "report"]).out == "report"


@pytest.mark.parametrize(
    "partial", [["1"], ["all", "--quick"], ["all", "--grid", "3"], ["2", "--out", "./report/"]]
)
def test_a_partial_run_refuses_to_write_the_committed_report(
    partial: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys
) -> None:
    from gpn_hil.cli import main

    monkeypatch.chdir(tmp_path)  # a report/ here is the one the guard protects
    (tmp_path / "report").mkdir()
    (tmp_path / "report" / "report.md").write_text("the committed report\n")
    arguments = ["experiment", *partial]
    arguments += [] if "--out" in partial else ["--out", "report"]
    assert main(arguments) == 2
    assert "written only by the full run" in capsys.readouterr().err
    assert (tmp_path / "report" / "report.md").read_text() == "the committed report\n"
    assert sorted(p.name for p in (tmp_path / "report").iterdir()) == ["report.md"]


@pytest.mark.stack
def test_demo_runs_the_stack_end_to_end(tmp_path: Path) -> None:
    # Seed 11: the first throw at target 2 meets the wall, so the demo shows the evidence it
    # infers (measured with the shipped GPN: at seeds 0-4 and 6-8 the first throw clears it;
    # at 5, 9 and 10 it meets it too, and at 5 the region keeps no candidate out, at 11 two).
    # That throw's gripper touches the wall (pybullet contact, the same every run); what the
    # tracker makes of a later ball that meets the wall's top edge, blocked or lost behind it,
    # would turn on the emulated cameras' frame phase against the throw's start, which is the
    # wall clock's (one CI run printed no "ball blocked"), so nothing here asserts it.
    # tests/hil/test_hil_stack.py picks seeds whose ball meets the wall.
    result = _run("demo", "--fast", "--out", str(tmp_path), "--seed", "11")
    out = result.stdout
    assert result.returncode == 0, out + result.stderr
    assert out.count("hit on attempt") == 3, out
    assert "\ntarget 2:" in out and "\ntarget 3:" in out, out
    target2 = out.split("\ntarget 2:")[1].split("\ntarget 3:")[0]
    assert "attempt  1: robot collision" in target2, out
    assert "obstacle evidence:" in target2, out
    assert "candidates out of the keep-out region" in target2, out
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "target1.png",
        "target2.png",
        "target3.png",
    ]


@pytest.mark.slow
def test_throw_demo_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "demo.png"
    result = _run("throw-demo", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "landed on floor" in result.stdout
    difference_cm = float(result.stdout.split("difference ")[1].split(" cm")[0])
    assert difference_cm < 2.0


def test_throw_demo_refuses_a_bad_policy(tmp_path: Path) -> None:
    out = tmp_path / "never.png"
    bad = ["0"] * 14 + ["-1"]
    result = _run("throw-demo", "--policy", *bad, "--out", str(out))
    assert result.returncode == 2
    assert "release_time" in result.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    ("arguments", "reason"),
    [
        (["--target", "nan", "0.5"], "target must be a finite number"),
        (["--target", "1", "0", "--tol", "-0.1"], "tolerance must be in"),
        (["--target", "1", "0", "--max-attempts", "0"], "max_attempts must be 1"),
        (["--target", "1", "0", "--timeout", "0"], "--timeout must be positive"),
    ],
)
def test_throw_refuses_bad_arguments_before_any_network_traffic(arguments, reason) -> None:
    # Nothing listens on the endpoint: a command that got as far as connecting would exit 3.
    from gpn_hil.hil.stack import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = _run("throw", *arguments, "--connect", endpoint)
    assert result.returncode == 2 and reason in result.stderr, result


@pytest.mark.parametrize(
    "command", [["throw", "--target", "1", "0"], ["home"], ["estop"], ["estop", "--release"]]
)
def test_client_commands_say_when_no_stack_answers(command) -> None:
    from gpn_hil.hil.stack import free_port

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    result = _run(*command, "--connect", endpoint)
    assert result.returncode == 3, result
    assert f"no stack at {endpoint}: is `gpn-hil up` running?" in result.stderr
    assert "Traceback" not in result.stderr
