"""README.md as written: every `vis-annotate` / `insta-dm` command of its shell blocks is a command
of the CLI, each option it names is listed by that command's --help, a choice given is one the
option accepts, and every other --option the text names belongs to some command. So the manual
cannot drift from the CLI."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import click
import pytest
from click.testing import CliRunner
from conftest import REPO

from insta_dm.cli import main as insta_dm_main
from vis_annotate.cli import main as vis_annotate_main

ROOT = REPO
README = ROOT / "README.md"
PROGRAMS = {"vis-annotate": vis_annotate_main, "insta-dm": insta_dm_main}
#: Options of other programs the README names in its prose (pip, torchrun).
FOREIGN_OPTIONS = {"--no-deps", "--nproc-per-node", "--index-url"}


def shell_commands(text: str) -> list[str]:
    """Each command line of the ```sh blocks, continuation lines joined, comments removed."""
    commands = []
    for block in re.findall(r"```sh\n(.*?)```", text, flags=re.S):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            line = re.sub(r"(^|\s)#.*$", "", line).strip()
            if line:
                commands.append(" ".join(line.split()))
    return commands


def cli_invocations(text: str) -> list[tuple[str, list[str]]]:
    """``(program, arguments)`` of every vis-annotate / insta-dm command of the shell blocks
    (``torchrun ... -m insta_dm.cli`` is insta-dm) and of the inline code spans that start with one."""
    found = []
    lines = shell_commands(text) + re.findall(r"`((?:vis-annotate|insta-dm) [^`]+)`", text)
    for line in lines:
        words = shlex.split(line)
        if words and words[0] == "torchrun" and "insta_dm.cli" in words:
            found.append(("insta-dm", words[words.index("insta_dm.cli") + 1 :]))
        elif words and Path(words[0]).name in PROGRAMS:
            found.append((Path(words[0]).name, words[1:]))
    return found


def help_examples(program: str, path: list[str] | None = None) -> list[str]:
    """The examples at the end of ``program PATH --help``, continuation lines joined."""
    result = CliRunner().invoke(PROGRAMS[program], [*(path or []), "--help"])
    assert result.exit_code == 0, result.output
    _, _, tail = result.output.partition("Examples:\n")
    return [" ".join(line.split()) for line in re.sub(r"\\\n\s*", " ", tail).splitlines() if line.strip()]


def _resolve(group: click.Group, words: list[str]) -> tuple[click.Command, list[str], list[str]]:
    """The (sub)command ``words`` name, the names leading to it, and the words left."""
    command, path = group, []
    words = list(words)
    while isinstance(command, click.Group):
        while words and words[0].startswith("-"):  # the group's own options (-v)
            option = words.pop(0)
            assert option in _options(command), f"{command.name}: unknown option {option}"
        if not words or words[0] == "COMMAND":
            return command, path, []
        name = words.pop(0)
        sub = command.get_command(click.Context(command), name)
        assert sub is not None, f"{' '.join(path) or 'main'}: no command {name!r}"
        command, path = sub, [*path, name]
    return command, path, words


def _options(command: click.Command) -> dict[str, click.Parameter]:
    return {
        opt: param
        for param in command.get_params(click.Context(command))
        if isinstance(param, click.Option)
        for opt in (*param.opts, *param.secondary_opts)
    }


def _help(program: str, path: list[str]) -> str:
    result = CliRunner().invoke(PROGRAMS[program], [*path, "--help"])
    assert result.exit_code == 0, result.output
    return result.output


def test_the_readme_names_commands():
    invocations = cli_invocations(README.read_text())
    programs = {program for program, _ in invocations}
    assert programs == {"vis-annotate", "insta-dm"}
    assert len(invocations) > 30


#: The README's commands, and the examples every --help ends with.
INVOCATIONS = cli_invocations(README.read_text()) + [
    (program, shlex.split(example)[1:]) for program in PROGRAMS for example in help_examples(program)
]


@pytest.mark.parametrize("program,words", INVOCATIONS, ids=lambda v: " ".join(v)[:60])
def test_each_readme_command_and_option_exists(program, words):
    command, path, rest = _resolve(PROGRAMS[program], words)
    shown = _help(program, path)
    options = _options(command)
    k = 0
    while k < len(rest):
        word = rest[k]
        k += 1
        if not word.startswith("--"):
            continue
        name, _, inline = word.partition("=")
        assert name in options, f"`{program} {' '.join(path)}` has no option {name}"
        assert re.search(rf"(^|[\s,/\[]){re.escape(name)}\b", shown), f"{name} not in --help of {path}"
        param = options[name]
        if param.is_flag or param.count:
            continue
        value = inline or (rest[k] if k < len(rest) else None)
        k += 0 if inline else 1
        if isinstance(param.type, click.Choice) and value is not None:
            assert value in param.type.choices, f"{name} {value}: not one of {param.type.choices}"


def _all_options() -> set[str]:
    found = set()

    def walk(command: click.Command) -> None:
        found.update(_options(command))
        if isinstance(command, click.Group):
            for name in command.list_commands(click.Context(command)):
                walk(command.get_command(click.Context(command), name))

    for main in PROGRAMS.values():
        walk(main)
    return found


def test_every_option_the_text_names_exists():
    text = README.read_text()
    named = set()
    for span in re.findall(r"`([^`\n]+)`", text):
        named.update(re.findall(r"(?<![\w-])(--[a-z][a-z0-9-]*)", span))
    unknown = sorted(named - _all_options() - FOREIGN_OPTIONS)
    assert not unknown, f"README.md names options no command has: {unknown}"


def test_scripts_and_make_targets_the_readme_runs_exist():
    makefile = (ROOT / "Makefile").read_text()
    for line in shell_commands(README.read_text()):
        words = shlex.split(line)
        if words[0] == "make":
            assert re.search(rf"^{re.escape(words[1])}:", makefile, flags=re.M), f"no make target {words[1]}"
        scripts = [w for w in words[1:] if w.endswith(".py") and "/" in w]
        for script in scripts:
            assert (ROOT / script).is_file(), f"README runs {script}, which does not exist"


def test_the_parser_sees_through_continuations_and_comments():
    text = "```sh\n# a comment\nvis-annotate render out \\\n    --mp4   # MP4s\n```\n"
    assert shell_commands(text) == ["vis-annotate render out --mp4"]
    assert cli_invocations(text) == [("vis-annotate", ["render", "out", "--mp4"])]


@pytest.mark.parametrize("program", sorted(PROGRAMS))
def test_each_commands_help_ends_with_its_own_examples(program):
    group = PROGRAMS[program]
    every = help_examples(program)
    assert len(every) >= 4
    for name in group.list_commands(click.Context(group)):
        own = [e for e in every if e.split()[1] == name]
        assert help_examples(program, [name]) == own, name
