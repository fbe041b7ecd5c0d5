"""The code blocks of the user pages run as written (docs/getting-started.md, docs/guide/*.md).

Conventions of the pages:

- ```bash and ```python blocks run in page order in one fresh temporary folder per page (the
  working directory), so that later blocks see the files earlier ones wrote; the python
  blocks of a page share one namespace; bash blocks run under ``bash -e`` with a timeout.
- A block with a fence title (```toml title="tiny.toml") is written to that file, relative to
  the folder, before the later blocks run; it is not run itself.
- ```text blocks and every other language are not run.
- A block is skipped (neither run nor written) when the line right before its opening fence is
  ``<!-- no-test: REASON -->``.

One test per page; a failure shows the page, the block's line, its text and its output.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import signal
import subprocess
import sys
import traceback
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"
#: seconds a block may run (a bash block's sweep included) before it fails
BLOCK_TIMEOUT_S = 900
RUN_LANGUAGES = ("bash", "python")

_FENCE = re.compile(r"^(?P<indent>[ \t]*)(?P<fence>`{3,}|~{3,})[ \t]*(?P<language>[\w+-]*)[ \t]*(?P<attrs>.*)$")
_TITLE = re.compile(r"""title\s*=\s*(?:"([^"]*)"|'([^']*)')""")
_SKIP = re.compile(r"^\s*<!--\s*no-test:\s*(?P<reason>.*?)\s*-->\s*$")


@dataclass(frozen=True)
class Block:
    """One fenced code block of a page."""

    language: str
    code: str
    line: int  # 1-based line of the opening fence
    title: str | None = None
    skip: str | None = None  # the reason of a <!-- no-test: REASON --> marker


class BlockFailed(AssertionError):
    """A block of a page failed; the message holds the page, line, block text and output."""


def parse_blocks(text: str) -> list[Block]:
    """The fenced code blocks of a Markdown page, in page order (indented fences too, dedented)."""
    lines = text.splitlines()
    blocks, i = [], 0
    while i < len(lines):
        match = _FENCE.match(lines[i])
        if not match:
            i += 1
            continue
        indent, fence = match.group("indent"), match.group("fence")
        close = re.compile(rf"^[ \t]*{re.escape(fence[0])}{{{len(fence)},}}[ \t]*$")
        body, j = [], i + 1
        while j < len(lines) and not close.match(lines[j]):
            line = lines[j]
            body.append(line[len(indent):] if line.startswith(indent) else line.lstrip())
            j += 1
        title = _TITLE.search(match.group("attrs"))
        previous = _SKIP.match(lines[i - 1]) if i > 0 else None
        blocks.append(Block(language=match.group("language").lower(), code="\n".join(body) + "\n", line=i + 1,
                            title=(title.group(1) or title.group(2)) if title else None,
                            skip=previous.group("reason") if previous else None))
        i = j + 1
    return blocks


def block_env() -> dict:
    """The test's environment for the blocks' subprocesses: this Python first on PATH, the repository importable."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, "PATH": os.pathsep.join([str(Path(sys.executable).parent),
                                                                         os.environ.get("PATH", "")]),
            "MPLBACKEND": "Agg", "NO_COLOR": "1"}


def _failure(page: str, block: Block, output: str) -> BlockFailed:
    return BlockFailed(f"{page}:{block.line}: ```{block.language} block failed\n--- block ---\n{block.code}"
                       f"--- output ---\n{output}")


@contextlib.contextmanager
def _alarm(seconds: float):
    """TimeoutError in the main thread after `seconds` (a python block has the bash blocks' limit)."""
    def expire(signum, frame):
        raise TimeoutError(f"the block ran longer than {seconds:g} s")

    if not hasattr(signal, "setitimer"):
        yield
        return
    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def run_page(text: str, folder: Path, page: str = "<page>", timeout_s: float = BLOCK_TIMEOUT_S) -> list[Block]:
    """Run the blocks of one page in `folder` by the module's conventions; return the blocks run or written.

    Raises BlockFailed at the first block that fails.
    """
    folder.mkdir(parents=True, exist_ok=True)
    namespace = {"__name__": "__main__"}
    env = block_env()
    done = []
    for block in parse_blocks(text):
        if block.skip is not None:
            continue
        if block.title is not None:
            target = folder / block.title
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_text(block.code)
            done.append(block)
        elif block.language == "bash":
            try:
                result = subprocess.run(["bash", "-e", "-c", block.code], cwd=folder, env=env, capture_output=True,
                                        text=True, timeout=timeout_s)
            except subprocess.TimeoutExpired as err:
                output = f"{err.stdout or ''}{err.stderr or ''}"
                raise _failure(page, block, f"timed out after {timeout_s:g} s\n{output}") from err
            if result.returncode != 0:
                raise _failure(page, block, f"exit status {result.returncode}\n{result.stdout}{result.stderr}")
            done.append(block)
        elif block.language == "python":
            output = io.StringIO()
            cwd = os.getcwd()
            saved = {k: os.environ.get(k) for k in ("MPLBACKEND",)}
            try:
                os.chdir(folder)
                os.environ["MPLBACKEND"] = "Agg"
                with contextlib.redirect_stdout(output), contextlib.redirect_stderr(output), _alarm(timeout_s):
                    exec(compile(block.code, f"{page}:{block.line}", "exec"), namespace)
            except BaseException:  # noqa: BLE001 - a block's SystemExit and errors alike fail the page
                raise _failure(page, block, output.getvalue() + traceback.format_exc()) from None
            finally:
                os.chdir(cwd)
                for key, value in saved.items():
                    if value is None:
                        os.environ.pop(key, None)
                    else:
                        os.environ[key] = value
            done.append(block)
    return done


def user_pages() -> list[Path]:
    """The pages whose blocks are run: docs/getting-started.md and docs/guide/*.md, those that exist."""
    pages = [DOCS / "getting-started.md"] + sorted((DOCS / "guide").glob("*.md"))
    return [page for page in pages if page.is_file()]


@pytest.mark.parametrize("page", user_pages(), ids=lambda p: p.relative_to(DOCS).as_posix())
def test_page_code_blocks_run(page, tmp_path):
    text = page.read_text()
    try:
        done = run_page(text, tmp_path / "work", page.relative_to(ROOT).as_posix())
    except BlockFailed as err:
        pytest.fail(str(err), pytrace=False)
    # every block not marked no-test was written or run: none was passed over
    expected = [b.line for b in parse_blocks(text)
                if b.skip is None and (b.title is not None or b.language in ("bash", "python"))]
    assert [b.line for b in done] == expected


# --------------------------------------------------------------------------- the harness itself

SAMPLE = '''\
# A sample page

```text
$ this is output, never run
false
```

```toml title="tiny.toml"
[grid]
delta = [0.5]
```

Not this one:

<!-- no-test: needs a cluster -->
```bash
exit 1
```

```bash
test -f tiny.toml
grep -c delta tiny.toml > count.txt
echo "bash sees $(cat count.txt)"
```

1. A step in a list:

    ```python
    import pathlib
    count = int(pathlib.Path("count.txt").read_text())
    ```

```python
assert count == 1, count
pathlib.Path("python.txt").write_text(str(count + 1))
print("python sees", count)
```

~~~~bash
test "$(cat python.txt)" = 2
python -c "import granjam, sys; assert sys.executable"
~~~~
'''


def test_parse_blocks_keeps_order_titles_skip_markers_and_indented_fences():
    blocks = parse_blocks(SAMPLE)
    assert [b.language for b in blocks] == ["text", "toml", "bash", "bash", "python", "python", "bash"]
    assert [b.title for b in blocks] == [None, "tiny.toml", None, None, None, None, None]
    assert [b.skip for b in blocks] == [None, None, "needs a cluster", None, None, None, None]
    lines = SAMPLE.splitlines()
    assert all(lines[b.line - 1].lstrip().startswith(("```", "~~~")) for b in blocks)
    assert blocks[1].code == "[grid]\ndelta = [0.5]\n"
    assert blocks[4].code.startswith("import pathlib\n")  # the list item's indentation is removed


def test_run_page_writes_titled_blocks_shares_files_and_one_namespace(tmp_path):
    done = run_page(SAMPLE, tmp_path)
    assert [b.language for b in done] == ["toml", "bash", "python", "python", "bash"]
    assert (tmp_path / "tiny.toml").read_text() == "[grid]\ndelta = [0.5]\n"
    assert (tmp_path / "count.txt").read_text().strip() == "1"
    assert (tmp_path / "python.txt").read_text() == "2"


@pytest.mark.parametrize("language, code, shown", [
    ("bash", "echo visible-output\nfalse\necho never", "visible-output"),
    ("python", "print('visible-output')\nraise ValueError('broken block')", "broken block"),
])
def test_a_failing_block_fails_with_its_text_and_output(tmp_path, language, code, shown):
    page = f"# Page\n\n```bash\necho first > first.txt\n```\n\n```{language}\n{code}\n```\n"
    with pytest.raises(BlockFailed) as err:
        run_page(page, tmp_path, "docs/guide/sample.md")
    message = str(err.value)
    assert "docs/guide/sample.md:7:" in message
    assert code.splitlines()[-1] in message and shown in message
    assert "never\n" not in message.split("--- output ---")[1]  # bash -e stopped at the failure
    assert (tmp_path / "first.txt").exists()


def test_a_block_past_its_timeout_fails(tmp_path):
    with pytest.raises(BlockFailed, match="timed out"):
        run_page("```bash\nsleep 5\n```\n", tmp_path, timeout_s=0.5)
    with pytest.raises(BlockFailed, match="longer than"):
        run_page("```python\nimport time\ntime.sleep(5)\n```\n", tmp_path, timeout_s=0.5)
