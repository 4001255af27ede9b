"""What `hil --version` and the commands' help tell a new user."""

from __future__ import annotations

from importlib import metadata

import pytest

from hil.cli import build_parser, main


def test_version_is_the_installed_package_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"hil (shovel-hil) {metadata.version('shovel-hil')}"


def test_every_option_of_every_command_has_help():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    missing = []
    for name, cmd in sub.choices.items():
        for action in cmd._actions:
            if action.option_strings and action.help in (None, ""):
                missing.append(f"hil {name} {'/'.join(action.option_strings)}")
    assert missing == []
