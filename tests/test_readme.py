"""The README's first lines are the two commands a newcomer types; CI must run the second."""

from __future__ import annotations

from pathlib import Path

import pytest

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


# The documents whose code blocks are run: the README and everything in docs/.
DOCUMENTS = ("README.md", *sorted(str(p.relative_to(ROOT)) for p in ROOT.glob("docs/*.md")))


@pytest.mark.parametrize("document", DOCUMENTS)
def test_python_examples_run(document: str, tmp_path, monkeypatch) -> None:
    import re

    blocks = re.findall(r"```python\n(.*?)```", ROOT.joinpath(document).read_text(), re.S)
    monkeypatch.chdir(tmp_path)
    for block in blocks:
        namespace: dict = {}
        exec(compile(block, document, "exec"), namespace)
        for value in namespace.values():
            if hasattr(value, "close") and type(value).__name__ == "BaxterEmulator":
                value.close()


def test_the_documents_have_python_examples() -> None:
    import re

    found = [d for d in DOCUMENTS if re.search(r"```python\n", ROOT.joinpath(d).read_text())]
    assert len(found) >= 2, found  # the models' sampler and the emulator's obstacle maps


def test_the_readme_wall_is_a_world_map_the_driver_takes() -> None:
    import json
    import re

    from gpn_hil.cli.demo import WALL
    from gpn_hil.motion.obstacles import ObstacleMap, check_world_map

    (block,) = re.findall(r"```json\n(.*?)```", ROOT.joinpath("README.md").read_text(), re.S)
    world = check_world_map(ObstacleMap.from_dict(json.loads(block), "README"), "README")
    assert world == ObstacleMap.load(ROOT / "examples" / "wall.json")  # the file it shows
    assert world.obstacles == (WALL,)  # the demo's wall


def test_no_document_points_outside_the_repository() -> None:
    import re

    for document in (*DOCUMENTS, "deploy/README.md"):
        text = ROOT.joinpath(document).read_text()
        assert "../shared" not in text and "DESIGN.md" not in text, document
        folder = ROOT.joinpath(document).parent
        for target in re.findall(r"\]\(([^)#\s]+)", text):
            if not target.startswith(("http://", "https://")):
                assert (folder / target).exists(), f"{document}: a link to {target} goes nowhere"
