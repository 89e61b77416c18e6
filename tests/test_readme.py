"""The README is executable: every shell command of it, in order, in an empty folder.

Documented in the README: ``pip install`` lines and ``python -m pytest`` (this suite) are
skipped; ``reproduce`` gets ``--flights 2`` and ``simulate`` ``--samples 801`` unless
``SINDYJAX_README_FULL=1``. Each ``sindyjax`` command runs through the console script's entry
point in this process (sharing compiled programs with the rest of the suite); it must exit 0
and create every file or folder it names with ``--out`` / ``--json``, and no command may read
a file that no earlier command made.
"""

import os
import re
import shlex
from pathlib import Path

import pytest

from sindyjax.cli._main import main

README = Path(__file__).resolve().parents[1] / "README.md"
SHORTEN = {"reproduce": ["--flights", "2"], "simulate": ["--samples", "801"]}


def readme_commands() -> list[list[str]]:
    """The commands of every ```bash block, in order, comments removed, `&&` chains split."""
    blocks = re.findall(r"```bash\n(.*?)```", README.read_text(), re.S)
    out = []
    for block in blocks:
        for line in block.splitlines():
            for part in line.split("&&"):
                words = shlex.split(part, comments=True)
                if words:
                    out.append(words)
    return out


def _skipped(words: list[str]) -> bool:
    return words[:2] == ["pip", "install"] or words[:3] == ["python", "-m", "pytest"]


def _flag_values(words: list[str], flags: tuple[str, ...]) -> list[str]:
    return [words[i + 1] for i, w in enumerate(words[:-1]) if w in flags]


@pytest.mark.slow
def test_every_readme_command_runs_in_order(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    commands = readme_commands()
    ran = 0
    for words in commands:
        if _skipped(words):
            continue
        assert words[0] == "sindyjax", f"the README runs {words[0]!r}, which this test cannot"
        argv = words[1:]
        if os.environ.get("SINDYJAX_README_FULL") != "1":
            argv = argv + SHORTEN.get(argv[0], [])
        for path in _flag_values(argv, ("--data", "--validate")):
            assert Path(path).exists(), f"{' '.join(words)} reads {path}, made by no earlier step"
        code = main(argv)
        out = capsys.readouterr()
        assert code == 0, f"{' '.join(words)} exited {code}:\n{out.err}"
        for path in _flag_values(argv, ("--out", "--json")):
            assert Path(path).exists(), f"{' '.join(words)} did not write {path}"
        assert out.out.strip(), f"{' '.join(words)} printed nothing"
        ran += 1
    assert ran >= 9  # reproduce, four simulates, two fits, control, discover
    assert sorted(p.name for p in (tmp_path / "reproduce_out").iterdir()) == [
        "inputs.png",
        "results.json",
        "states.png",
        "xi.png",
    ]
