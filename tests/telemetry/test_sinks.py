"""--rerun spec parsing, defaults and the argparse options."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from hil.telemetry import RerunSinkSpec, RerunSpecError, add_rerun_argument, parse_rerun_spec
from hil.telemetry.sinks import DEFAULT_VIEWER_URL


def test_save_and_spawn_combine() -> None:
    spec = parse_rerun_spec("save:run.rrd,spawn")
    assert spec.save_paths == (Path("run.rrd"),)
    assert spec.spawn
    assert spec.spawn_memory_limit == "25%"
    assert not spec.serve and not spec.connect_urls and not spec.disabled


@pytest.mark.parametrize("limit", ["25%", "100%", "1GB", "512MB", "1.5GiB"])
def test_spawn_memory_limits(limit: str) -> None:
    assert parse_rerun_spec(f"spawn:{limit}").spawn_memory_limit == limit


def test_connect_default_and_explicit_urls() -> None:
    assert parse_rerun_spec("connect").connect_urls == (DEFAULT_VIEWER_URL,)
    url = "rerun+http://127.0.0.1:9999/proxy"
    spec = parse_rerun_spec(f"connect:{url}, save:/tmp/a b.rrd")
    assert spec.connect_urls == (url,)
    assert spec.save_paths == (Path("/tmp/a b.rrd"),)


def test_serve_ports() -> None:
    assert parse_rerun_spec("serve").serve_web_port == 9090
    assert parse_rerun_spec("serve:8123").serve_web_port == 8123


def test_none_disables_everything() -> None:
    spec = parse_rerun_spec("none")
    assert spec.disabled and spec.is_empty
    assert spec.resolve(Path("runs/x/telemetry.rrd")).save_paths == ()


def test_default_save_is_added_next_to_the_run() -> None:
    default = Path("runs/42/controller.rrd")
    assert RerunSinkSpec().resolve(default).save_paths == (default,)
    assert parse_rerun_spec("spawn").resolve(default).save_paths == (default,)
    assert parse_rerun_spec("save").resolve(default).save_paths == (default,)
    # An explicit file replaces the default one.
    assert parse_rerun_spec("save:mine.rrd").resolve(default).save_paths == (Path("mine.rrd"),)
    assert parse_rerun_spec("save,save:mine.rrd").resolve(default).save_paths == (Path("mine.rrd"), default)


def test_bare_save_without_run_dir_is_an_error() -> None:
    with pytest.raises(RerunSpecError, match="run directory"):
        parse_rerun_spec("save").resolve(None)


@pytest.mark.parametrize(
    ("spec", "reason"),
    [
        ("", "empty spec"),
        ("  ", "empty spec"),
        ("save:run.txt", "must end in .rrd"),
        ("save:", "empty argument"),
        ("spawn,,save:a.rrd", "empty item"),
        ("upload:foo", "unknown sink 'upload'"),
        ("spawn:lots", "memory limit 'lots'"),
        ("spawn:0%", "memory limit"),
        ("spawn:150%", "memory limit"),
        ("spawn,spawn", "'spawn' given twice"),
        ("save:a.rrd,save:a.rrd", "given twice"),
        ("connect:http://example.com", "must look like rerun"),
        ("connect,connect", "given twice"),
        ("serve:http", "not a number"),
        ("serve:70000", "outside 1..65535"),
        ("serve:9876", "gRPC server's port"),
        ("spawn,serve", "pick one"),
        ("none,save:a.rrd", "cannot be combined"),
        ("none:x", "takes no argument"),
    ],
)
def test_bad_specs_raise_value_error_with_reason(spec: str, reason: str) -> None:
    with pytest.raises(ValueError, match=reason) as info:
        parse_rerun_spec(spec)
    assert isinstance(info.value, RerunSpecError)


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="hil sim")
    add_rerun_argument(parser)
    return parser


def test_argparse_options_parse_to_a_spec() -> None:
    args = make_parser().parse_args(["--rerun", "save:a.rrd,connect", "--recording-id", "run-7"])
    assert args.rerun == parse_rerun_spec("save:a.rrd,connect")
    assert args.recording_id == "run-7"
    defaults = make_parser().parse_args([])
    assert defaults.rerun == RerunSinkSpec()
    assert defaults.recording_id is None


def test_argparse_reports_the_reason(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        make_parser().parse_args(["--rerun", "spawn:lots"])
    assert "memory limit 'lots'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        make_parser().parse_args(["--recording-id", "has space"])
    assert "--recording-id 'has space'" in capsys.readouterr().err
