"""Every command's help is complete: each option and argument says what it is, and its default."""

from __future__ import annotations

import argparse

import pytest

from magalign.cli.main import build_parser


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    (commands,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(commands.choices)


def _stated(action: argparse.Action) -> bool:
    """Whether an option's default is worth stating: one the user gets without giving it."""
    if isinstance(action, argparse._StoreConstAction | argparse._StoreTrueAction):
        return False
    if action.default in (None, argparse.SUPPRESS):
        return False
    # An empty list (a repeatable option) has no value to state: its help says what happens.
    return not (isinstance(action.default, list | tuple) and not action.default)


COMMANDS = _commands()


def test_the_commands_are_walked():
    assert {"fit", "apply", "info", "simulate", "demo"} <= set(COMMANDS)


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_help_and_a_description(name):
    parser = build_parser()
    (commands,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    helps = {choice.dest: choice.help for choice in commands._choices_actions}
    assert helps.get(name), f"`magalign {name}` has no one-line help in `magalign --help`"
    assert COMMANDS[name].description, f"`magalign {name} --help` has no description"


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_option_has_help_and_states_its_default(name):
    problems = []
    for action in COMMANDS[name]._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        label = "/".join(action.option_strings) or action.metavar or action.dest
        if not action.help:
            problems.append(f"`magalign {name}` {label} has no help text")
        elif _stated(action) and "default" not in action.help:
            problems.append(f"`magalign {name}` {label} does not state its default")
    assert not problems, "; ".join(problems)


def test_method_names_every_choice():
    (method,) = [a for a in COMMANDS["fit"]._actions if "--method" in a.option_strings]
    assert method.choices
    for choice in method.choices:
        assert f"{choice}:" in method.help


def test_the_walk_would_catch_a_missing_help():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    (seed,) = [a for a in parser._actions if "--seed" in a.option_strings]
    assert _stated(seed)
    assert "default" not in seed.help
