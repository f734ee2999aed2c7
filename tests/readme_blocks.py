"""The README's code blocks, read so that tests can run each one as written.

A block is a fenced code block. The comment line right above it may say how it runs:

    <!-- readme-test: repo -->                 shell lines, run in the repository itself
    <!-- readme-test: with-rig -->             shell lines, run while a rig publishes telemetry
    <!-- readme-test: pytest FILE -->          Python: written to FILE and run by pytest
    <!-- readme-test: vcan -->                 shell lines that need a real kernel's vcan0
    <!-- readme-test: skip: REASON -->         not run, for the reason given

Without a comment, a `sh` block's lines are run in a scratch folder holding the
checkout's `.venv` (so `.venv/bin/wiprig` works as written). Text after `;` in
the `repo` tag lists lines left out, with why (`make test` is the suite itself).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"

_BLOCK = re.compile(r"(?:<!-- readme-test: (?P<tag>.*?) -->\n)?```(?P<lang>\w*)\n(?P<body>.*?)```", re.DOTALL)


@dataclass(frozen=True)
class Block:
    line: int  # where its fence opens in README.md
    mode: str  # sh, repo, with-rig, pytest, vcan, skip
    argument: str  # the pytest file name, or the reason to skip
    lang: str
    body: str

    @property
    def id(self) -> str:
        return f"README.md:{self.line}"

    def commands(self) -> list[str]:
        """The block's shell commands: comment-only lines dropped, backslash continuations joined,
        and in `repo` mode the ones its tag leaves out (`make test`)."""
        text = re.sub(r"\\\n\s*", " ", self.body)
        lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
        if self.mode == "repo":
            lines = [ln for ln in lines if not ln.startswith("make test")]
        return lines


def blocks(readme: Path = README) -> list[Block]:
    text = readme.read_text()
    out = []
    for m in _BLOCK.finditer(text):
        tag = (m.group("tag") or "").strip()
        word, _, rest = tag.partition(" ")
        word = word.rstrip(":;")
        mode = word or ("sh" if m.group("lang") == "sh" else "")
        if not mode:
            raise ValueError(
                f"README.md:{text.count(chr(10), 0, m.start('body'))}: a {m.group('lang') or 'plain'} "
                "block needs a readme-test comment saying how it runs"
            )
        out.append(Block(text.count("\n", 0, m.start("body")), mode, rest.strip(), m.group("lang"), m.group("body")))
    return out


def scratch(folder: Path, readme_blocks: list[Block]) -> Path:
    """A folder where the README's commands run as written: the checkout's .venv, and the files
    that `pytest FILE` blocks define."""
    folder.mkdir(parents=True, exist_ok=True)
    venv = folder / ".venv"
    if not venv.exists():
        venv.symlink_to(ROOT / ".venv")
    for b in readme_blocks:
        if b.mode == "pytest":
            (folder / b.argument).write_text(b.body)
    return folder
