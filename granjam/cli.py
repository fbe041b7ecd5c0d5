"""What the project's commands share: their list, their exit codes and a one-line summary of each.

`python -m sweeps` and `python -m granjam` print the list of their package's commands with
`command_list`; docs/gen_reference.py writes the command reference (docs/reference/cli.md)
from the same `COMMANDS`, each command's `build_parser()` and `EXIT_CODES`.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import importlib.util
from dataclasses import dataclass
from pathlib import Path

#: exit codes of the commands, one meaning each (docs/guide/running.md, "Exit codes"); each command ends with some
#: of them
OK = 0
RUNS_FAILED = 1
BAD_INPUT = 2
STORE_CONFLICT = 3
CLUSTER_UNREACHABLE = 4
STORAGE_ERROR = 5
INTERRUPTED = 130

EXIT_CODES = {
    OK: "done: the command did what it was asked",
    RUNS_FAILED: "some runs failed: the sweep finished, and the summary names each failed run with its reason; "
                 "running the same command again retries them",
    BAD_INPUT: "bad input: an invalid spec, argument, file or store path, refused with a message naming it before "
               "anything is computed (argparse's usage errors too)",
    STORE_CONFLICT: "store conflict: the store is locked by another coordinator or holds runs of a spec whose "
                    "shared parameters differ",
    CLUSTER_UNREACHABLE: "cluster unreachable: the scheduler given with --scheduler did not answer within "
                         "--connect-timeout",
    STORAGE_ERROR: "storage error: the store could not be written (disk full, permissions); what was stored "
                   "stays whole",
    INTERRUPTED: "interrupted: Ctrl-C or SIGTERM; finished runs are kept, running runs checkpointed, the lock "
                 "released; the same command resumes",
}


def exit_codes_of(module: str) -> tuple[int, ...]:
    """Return the exit codes a command module's ``main()`` can return, read from its source.

    Follows ``main`` and the module functions it returns the result of (``return
    _main(args)``), collecting the integer literals (and EXIT_CODES names of this module)
    of their return statements, conditional expressions included, and of their
    ``sys.exit(N)`` / ``parser.exit(N)`` calls; ``return err.exit_code`` stands for every
    ``exit_code = N`` the module assigns (its exception classes). BAD_INPUT is always one
    (argparse's usage errors exit with 2).

    Parameters
    ----------
    module : str
        Importable module name ("sweeps.run"); it is parsed, not imported.

    Returns
    -------
    tuple of int
        The codes, sorted.
    """
    source = importlib.util.find_spec(module).origin
    tree = ast.parse(Path(source).read_text())
    functions = {node.name: node for node in tree.body if isinstance(node, ast.FunctionDef)}
    named = {name: value for name, value in globals().items()
             if name.isupper() and isinstance(value, int) and value in EXIT_CODES}

    def literals(expr) -> set[int]:
        if isinstance(expr, ast.Constant) and isinstance(expr.value, int) and not isinstance(expr.value, bool):
            return {expr.value}
        if isinstance(expr, ast.IfExp):
            return literals(expr.body) | literals(expr.orelse)
        if isinstance(expr, ast.Attribute) and expr.attr == "exit_code":
            return assigned_exit_codes
        name = expr.id if isinstance(expr, ast.Name) else expr.attr if isinstance(expr, ast.Attribute) else None
        return {named[name]} if name in named else set()

    assigned_exit_codes = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "exit_code" for t in node.targets):
            assigned_exit_codes |= literals(node.value)
    codes, seen, todo = {BAD_INPUT}, set(), ["main"]
    while todo:
        name = todo.pop()
        if name in seen or name not in functions:
            continue
        seen.add(name)
        for node in ast.walk(functions[name]):
            if isinstance(node, ast.Return) and node.value is not None:
                codes |= literals(node.value)
                call = node.value
                if isinstance(call, ast.Call) and isinstance(call.func, ast.Name):
                    todo.append(call.func.id)
            elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "exit"
                  and node.args):
                codes |= literals(node.args[0])
    return tuple(sorted(codes))


@dataclass(frozen=True)
class Command:
    """One command of the project, run as ``python -m <name>``.

    Parameters
    ----------
    name : str
        The module ``python -m`` runs ("sweeps.report").
    module : str
        The module whose ``build_parser()`` and ``main()`` make the command ("sweeps.report.cli").
    """

    name: str
    module: str

    @property
    def package(self) -> str:
        """The top-level package ("sweeps") whose ``python -m`` lists the command."""
        return self.name.split(".", 1)[0]

    @property
    def exit_codes(self) -> tuple[int, ...]:
        """The keys of EXIT_CODES the command can end with (`exit_codes_of` its module)."""
        return exit_codes_of(self.module)

    def build_parser(self) -> argparse.ArgumentParser:
        """Build the command's argument parser with its module's ``build_parser()``."""
        return importlib.import_module(self.module).build_parser()


#: every command, in the order the listings and the command reference show them
COMMANDS = (
    Command("sweeps.run", "sweeps.run"),
    Command("sweeps.status", "sweeps.status"),
    Command("sweeps.export", "sweeps.export"),
    Command("sweeps.report", "sweeps.report.cli"),
    Command("sweeps.archive", "sweeps.archive"),
    Command("granjam.analyze", "granjam.analyze"),
    Command("granjam.bench", "granjam.bench"),
    Command("cluster.slurm", "cluster.slurm"),
    Command("cluster.warmup", "cluster.warmup"),
)


def summary(description: str) -> str:
    """Return the first sentence of a parser description: its first line, up to the first ". "."""
    line = description.strip().splitlines()[0].strip() if description and description.strip() else ""
    head, dot, _ = line.partition(". ")
    return head + "." if dot else line


def command_list(package: str) -> str:
    """Return the text `python -m <package>` prints: each command of the package with its summary line.

    Parameters
    ----------
    package : str
        "sweeps", "granjam" or "cluster".

    Returns
    -------
    str
        A heading line, then one line per command (``python -m <name>`` padded, then the summary).
    """
    commands = [c for c in COMMANDS if c.package == package]
    names = [f"python -m {c.name}" for c in commands]
    width = max(len(name) for name in names)
    lines = [f"{package} commands (each takes --help and --version):", ""]
    for name, command in zip(names, commands):
        lines.append(f"  {name:<{width}}  {summary(command.build_parser().description or '')}")
    return "\n".join(lines)


__all__ = ["EXIT_CODES", "OK", "RUNS_FAILED", "BAD_INPUT", "STORE_CONFLICT", "CLUSTER_UNREACHABLE", "STORAGE_ERROR",
           "INTERRUPTED", "Command", "COMMANDS", "exit_codes_of", "summary", "command_list"]
