"""The CLI assembles its sub-commands and applies the same conventions to all of them (plug-ins
included): -v/-q/--log-json in any position, defaults in --help, help text on every option,
one-line errors with exit 2 (usage) or 1 (failure), light imports for a fast --help."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from peer.cli import build_parser, error_message, main, parse_args
from peer.commands import target_type

REPO = Path(__file__).resolve().parents[3]


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """The real `havealook` in a fresh process (this tree's code)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", "peer.cli", *args], capture_output=True, text=True,
                          timeout=120, env=env, cwd=cwd)


def _parsers(parser: argparse.ArgumentParser, path: str = "havealook"):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _parsers(child, f"{path} {name}")


def test_help_lists_world_command(capsys):
    parser = build_parser()
    text = parser.format_help()
    assert "world" in text


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
    assert "usage" in capsys.readouterr().out


def test_every_option_has_help_and_every_default_is_shown():
    parsers = dict(_parsers(build_parser()))
    # the plug-ins of simulations/ get the same treatment as the built-in commands
    assert {"havealook store build", "havealook guide", "havealook world render", "havealook demo"} <= set(parsers)
    for path, p in parsers.items():
        for a in p._actions:
            if isinstance(a, argparse._HelpAction | argparse._SubParsersAction):
                continue
            assert a.help and a.help.strip(), f"{path} {a.option_strings or a.dest}: no help text"
        text = p.format_help()
        for opt in ("-v, --verbose", "-q, --quiet", "--log-json"):
            assert opt in text, f"{path}: {opt} missing"
    render = parsers["havealook world render"].format_help()
    assert "world seed (default: 0)" in render
    build = " ".join(parsers["havealook store build"].format_help().split())
    assert "(default: 4000)" in build  # --max-features: peer.config.FeatureConfig.max_features
    assert "(default: None)" not in build and "(default: False)" not in build


@pytest.mark.parametrize("argv, verbosity", [
    (["-v", "store", "info", "--db", "x"], 1),
    (["store", "info", "--db", "x", "-v"], 1),
    (["store", "-v", "info", "--db", "x"], 1),
    (["-v", "store", "info", "-v", "--db", "x"], 2),
    (["store", "info", "--db", "x", "-vv"], 2),
    (["store", "info", "--db", "x", "-q"], -1),
    (["-q", "world", "list", "--quiet"], -2),
    (["world", "list", "-v", "-q"], 0),
])
def test_verbosity_in_any_position(argv, verbosity):
    args = parse_args(build_parser(), argv)
    assert args.verbosity == verbosity
    assert args.quiet == (verbosity < 0) and args.verbose == max(verbosity, 0)


def test_log_json_in_any_position():
    for argv in (["--log-json", "world", "list"], ["world", "list", "--log-json"], ["world", "--log-json", "list"]):
        assert parse_args(build_parser(), argv).log_json is True
    assert parse_args(build_parser(), ["world", "list"]).log_json is False


def test_one_spelling_of_target():
    assert target_type("12,34.5") == (12.0, 34.5)
    assert target_type("12, 34") == (12.0, 34.0)
    for bad in ("12", "1,2,3", "a,b", "nan,1", "inf,2"):
        with pytest.raises(argparse.ArgumentTypeError):
            target_type(bad)
    parsers = dict(_parsers(build_parser()))
    takes_target = {path: p for path, p in parsers.items() if "--target" in p._option_string_actions}
    assert {"havealook guide", "havealook look"} <= set(takes_target)
    for path, p in takes_target.items():
        action = p._option_string_actions["--target"]
        assert action.type is target_type and action.nargs is None, path


def test_help_imports_no_heavy_module():
    # `havealook --help` / `havealook SUB --help` stay fast because no command module imports these
    # at module level (they cost ~2 s on these machines: scipy.stats, cv2, numpy, aiohttp)
    code = (
        "import sys, peer.cli; p = peer.cli.build_parser(); p.format_help(); "
        "heavy = ('numpy', 'cv2', 'scipy', 'sofa_store', 'aiohttp', 'segno', 'tqdm', 'simulations.world', "
        "'peer.net.node', 'peer.guidance', 'peer.features'); "
        "print(sorted(m for m in heavy if m in sys.modules))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "PYTHONPATH": str(REPO)})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_usage_errors_are_one_line_exit_2(tmp_path):
    for argv, needle in (
        (["nosuchcommand"], "invalid choice"),
        (["store", "build"], "required"),
        (["guide", "--db", "x", "--initial", "a", "--destination", "b", "--target", "12"], "--target"),
        (["world", "render", "--scene", "park1", "--out", str(tmp_path), "--seed", "x"], "--seed"),
    ):
        r = _cli(*argv)
        assert r.returncode == 2, (argv, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and "error:" in lines[0] and needle in lines[0], (argv, r.stderr)
        assert "Traceback" not in r.stderr


def test_failure_is_one_line_exit_1_and_json_with_log_json(tmp_path):
    missing = tmp_path / "missing.sqlite"
    r = _cli("store", "info", "--db", str(missing))
    assert r.returncode == 1 and r.stdout == ""
    assert r.stderr.strip() == f"havealook store info: error: store file not found: {missing}"
    r = _cli("store", "info", "--db", str(missing), "-v")  # -v: the traceback too, then the same line
    assert r.returncode == 1 and "Traceback" in r.stderr
    assert r.stderr.strip().splitlines()[-1] == f"havealook store info: error: store file not found: {missing}"
    r = _cli("store", "info", "--db", str(missing), "--log-json")
    assert r.returncode == 1
    (line,) = r.stderr.strip().splitlines()
    rec = json.loads(line)
    assert rec["level"] == "ERROR" and "store file not found" in rec["msg"] and rec["ts"].endswith("Z")


def test_error_message_is_one_line():
    assert error_message(ValueError("bad\n  thing")) == "bad thing"
    assert error_message(TypeError("x")).startswith("unexpected TypeError: x")
    assert "missing.db" in error_message(FileNotFoundError(2, "No such file or directory", "missing.db"))


def test_world_list_json_is_the_last_line(capsys):
    assert main(["world", "list", "--json"]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    scenes = json.loads(out[-1])["scenes"]
    assert {"urban1", "park1"} <= set(scenes) and all(n > 0 for n in scenes.values())
