"""The README's first lines are the two commands a newcomer types; CI must run the second."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    lines = ROOT.joinpath("README.md").read_text().splitlines()
    fence = [i for i, line in enumerate(lines[:20]) if line.startswith("```")]
    assert len(fence) >= 2, "the README must open with a fenced block of the two commands"
    return [line for line in lines[fence[0] + 1 : fence[1]] if line and not line.startswith("#")]


def test_readme_opens_with_main_job_and_test_commands() -> None:
    main_job, tests = _readme_commands()
    assert "pip install torch==2.13.0" in main_job and "gpn-hil " in main_job
    assert "pip install torch==2.13.0" in tests and "pytest" in tests


def test_ci_runs_the_readme_test_command() -> None:
    _, tests = _readme_commands()
    ci_lines = ROOT.joinpath(".ci/run").read_text().splitlines()
    assert tests in ci_lines


def test_readme_python_examples_run(tmp_path, monkeypatch) -> None:
    import re

    blocks = re.findall(r"```python\n(.*?)```", ROOT.joinpath("README.md").read_text(), re.S)
    assert blocks
    monkeypatch.chdir(tmp_path)
    for block in blocks:
        namespace: dict = {}
        exec(compile(block, "README.md", "exec"), namespace)
        for value in namespace.values():
            if hasattr(value, "close") and type(value).__name__ == "BaxterEmulator":
                value.close()
