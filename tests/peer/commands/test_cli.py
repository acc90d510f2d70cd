"""The CLI assembles its sub-commands and answers --help."""

from peer.cli import build_parser, main


def test_help_lists_world_command(capsys):
    parser = build_parser()
    text = parser.format_help()
    assert "world" in text


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage" in capsys.readouterr().out
