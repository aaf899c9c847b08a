"""A user's mistakes: one line naming what is wrong, an exit status from
companion.exit_codes, no traceback, nothing lost — and before torch is imported where the
mistake can be seen without it (a bad plan or config is reported in about a second)."""

from __future__ import annotations

import json
import logging
import math
import socket
import subprocess
import sys
import time

import pytest
from rotorloc.companion.cli import build_parser, error_message, main
from rotorloc.companion.exit_codes import ExitCode

# Runs `rotorloc ARGS` and reports on stderr whether torch was imported by then.
_PROBE = (
    "import sys; from rotorloc.companion.cli import main; rc = main(sys.argv[1:]); "
    "print('torch imported' if 'torch' in sys.modules else 'torch not imported', file=sys.stderr); sys.exit(rc)"
)


def _cli(*args: str, timeout: float = 120) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", _PROBE, *args], capture_output=True, text=True, timeout=timeout)
    return proc, time.monotonic() - t0


def _one_error_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("rotorloc: error:")]
    assert len(errors) == 1, stderr
    return errors[0]


def _companion_config(tmp_path, url: str, extra: str = "") -> str:
    cfg = tmp_path / "companion.toml"
    cfg.write_text(f'[link]\nurl = "{url}"\n{extra}')
    return str(cfg)


def test_a_missing_serial_device_is_exit_4_in_seconds_before_torch(tmp_path):
    cfg = _companion_config(tmp_path, "serial:///dev/ttyROTORLOC_NONE:921600")
    proc, took = _cli("companion", "--config", cfg)
    assert proc.returncode == ExitCode.UNAVAILABLE  # systemd restarts: the USB device may appear
    assert "serial device /dev/ttyROTORLOC_NONE does not exist" in _one_error_line(proc.stderr)
    assert "torch not imported" in proc.stderr
    assert took < 30, took  # was an uncaught SerialException and 68 s to exit


def test_a_host_name_that_does_not_resolve_is_named(tmp_path):
    cfg = _companion_config(tmp_path, "udpout://no-such-host.invalid:14580")
    proc, _ = _cli("companion", "--config", cfg)
    assert proc.returncode == ExitCode.UNAVAILABLE
    assert "host name 'no-such-host.invalid' does not resolve" in _one_error_line(proc.stderr)


def test_web_view_on_a_busy_port_is_one_line(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        cfg = _companion_config(tmp_path, "udpout://127.0.0.1:9", f'[view]\nmode = "web"\nweb_port = {port}\n')
        proc, _ = _cli("companion", "--config", cfg)
    assert proc.returncode == ExitCode.UNAVAILABLE
    assert f"view.web_port: TCP port {port} is already in use" in _one_error_line(proc.stderr)


def test_a_garbage_plan_is_reported_before_torch_in_the_demo_and_the_companion(tmp_path):
    plan = tmp_path / "plan.json"
    plan.write_text("garbage")
    proc, took = _cli("demo", "--plan", str(plan), "--view", "none")
    assert proc.returncode == ExitCode.USAGE
    assert f"{plan}: not valid JSON" in _one_error_line(proc.stderr)
    assert "torch not imported" in proc.stderr  # measured 1.2 s on the loaded 2-core machine (was 85 s)
    assert took < 20, took
    cfg = _companion_config(tmp_path, "udpout://127.0.0.1:9", f'[modulation]\nplan = "{plan}"\n')
    proc, _ = _cli("companion", "--config", cfg)
    assert proc.returncode == ExitCode.USAGE and "not valid JSON" in _one_error_line(proc.stderr)
    assert "torch not imported" in proc.stderr


def test_a_training_config_of_the_wrong_type_names_the_key_before_torch(tmp_path):
    cfg = tmp_path / "train.toml"
    cfg.write_text('name = "x"\nbatch_size = "sixteen"\n')
    proc, _ = _cli("train", "--config", str(cfg), "--out", str(tmp_path / "run"))
    assert proc.returncode == ExitCode.USAGE
    assert "batch_size: expected an integer, got 'sixteen'" in _one_error_line(proc.stderr)
    assert "torch not imported" in proc.stderr
    assert not (tmp_path / "run").exists()


def test_training_config_types_are_checked_field_by_field():
    from rotorloc.models.neural.config import train_config_from_dict

    with pytest.raises(ValueError, match=r"conv_kernel: expected 3 values, got 2"):
        train_config_from_dict({"net": {"conv_kernel": [3, 3]}})
    with pytest.raises(ValueError, match=r"network_lr: expected a number, got 'fast'"):
        train_config_from_dict({"network_lr": "fast"})
    cfg = train_config_from_dict({"sensor_snr_db": [20, "inf"], "batch_size": 8, "network_lr": 1})
    assert cfg.sensor_snr_db == (20.0, math.inf) and cfg.batch_size == 8 and cfg.network_lr == 1.0


def test_train_on_cuda_without_cuda_is_one_line(tmp_path, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    out = tmp_path / "run"
    rc = main(["train", "--config", "configs/train/tiny.toml", "--out", str(out), "--device", "cuda"])
    assert rc == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "rotorloc: error: --device cuda: " in err and err.rstrip().endswith("use --device cpu")
    assert not out.exists()


def test_demo_with_an_unknown_estimator_names_the_known_ones(capsys):
    assert main(["demo", "--estimator", "kalman", "--view", "none"]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "--estimator 'kalman' is unknown (known: physics, " in err and "neural" in err


def test_demo_in_an_unknown_room_names_the_shipped_ones(capsys):
    assert main(["demo", "--room", "attic", "--view", "none"]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "--room 'attic': setup 'attic': no such file, and not a shipped setup (" in err
    assert "reference" in err and "room3d-5x5x3" in err


def test_mock_fc_with_an_unknown_angle_sensor_names_the_known_ones(capsys):
    assert main(["mock-fc", "--angle-sensor", "laser", "--duration", "1"]) == ExitCode.USAGE
    err = capsys.readouterr().err
    assert "--angle-sensor: angle sensor kind 'laser': expected one of ('encoder', 'erpm')" in err


def test_mock_fc_on_a_busy_port_is_exit_4(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        assert main(["mock-fc", "--port", str(port), "--duration", "1"]) == ExitCode.UNAVAILABLE
    assert f"UDP port {port} on 127.0.0.1 is already in use" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args, message",
    [
        (["sim", "dataset", "--out", "x.h5", "--grid", "0"], "argument --grid: expected an integer ≥ 1, got 0"),
        (["demo", "--duration", "-5"], "argument --duration: expected a finite number > 0, got -5"),
        (["mock-fc", "--port", "70000"], "argument --port: expected a port number 0..65535, got 70000"),
        (["--log-level", "loud", "files", "list"], "argument --log-level: invalid choice: 'LOUD'"),
    ],
)
def test_bad_numbers_on_the_command_line_are_refused_by_the_parser(args, message, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == ExitCode.USAGE
    assert message in capsys.readouterr().err


def test_link_url_errors_name_the_field_once():
    from rotorloc.companion.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError) as exc:
        config_from_dict({"link": {"url": "tcp://x"}})
    assert str(exc.value).startswith("link.url: cannot parse link URL 'tcp://x'")
    with pytest.raises(ConfigError, match=r"^link.url: expected a string, got 5$"):
        config_from_dict({"link": {"url": 5}})


def test_error_messages_carry_no_repr_quotes():
    assert error_message(KeyError("unknown estimator 'kalman'; registered: ml")) == (
        "unknown estimator 'kalman'; registered: ml"
    )
    assert error_message(FileNotFoundError(2, "No such file or directory", "x.toml")) == (
        "x.toml: No such file or directory"
    )


def test_the_demo_summary_is_valid_json_and_explains_a_run_without_estimates():
    from rotorloc.companion.demo_report import explain, json_safe

    summary = {
        "estimates_published": 0,
        "rms_error_xy_m": math.nan,
        "latency_fc_mean_s": math.inf,
        "windows": 0,
        "windows_rejected": {},
        "modulation_waited_for": {"not hovering": 40, "not armed": 2},
        "flight_s": 95.0,
        "duration_s": 60.0,
    }
    safe = json_safe(summary)
    assert json.loads(json.dumps(safe, allow_nan=False))["rms_error_xy_m"] is None
    why = explain(summary)
    assert "the modulation never ran; it waited for 'not hovering' in 40 of 42 checks" in why[0]
    assert any("RMS error, rate and latency are null" in w for w in why)
    assert any("60 s of flight took 95 s of wall time" in w for w in why)
    refused = explain({"estimates_published": 0, "windows": 9, "windows_rejected": {"late": 7, "yaw": 2}})
    assert refused[0] == "9 windows, none published: most were refused as 'late' (7)"
    behind = explain({"estimates_published": 0, "windows": 0, "windows_rejected": {"late": 8}})
    assert behind[0].startswith("all 8 windows came late: the world's audio or the estimator fell behind")
    stale = explain({"estimates_published": 0, "windows": 5, "estimates_stale": 5, "estimator_s_median": 2.1})
    assert stale[0].startswith("5 estimates were older than publish.max_estimate_age_s when ready")
    assert "(the estimator took 2.10 s a window)" in stale[0]
    held = explain({"estimates_published": 0, "windows": 6, "estimates_unsynced": 6})
    assert held[0].startswith("6 estimates were held: PX4's TIMESYNC filter never converged")


def test_a_missing_audio_device_is_logged_once_then_once_a_minute(monkeypatch):
    from rotorloc.companion import capture

    now = [100.0]
    monkeypatch.setattr(capture.time, "monotonic", lambda: now[0])
    records: list[logging.LogRecord] = []
    catcher = logging.Handler(logging.WARNING)
    catcher.emit = records.append  # type: ignore[method-assign]
    capture.log.addHandler(catcher)
    try:
        failures = capture.OpenFailures()
        for _ in range(121):  # 60 s of retries every 0.5 s
            failures.log(OSError("no device"))
            now[0] += 0.5
    finally:
        capture.log.removeHandler(catcher)
    warnings = [r.getMessage() for r in records]
    assert len(warnings) == 2, warnings
    assert warnings[0].startswith("audio open failed: no device")
    assert warnings[1] == "audio open still failing: 121 attempts in 60 s: no device"


def test_version_and_log_level(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.startswith("rotorloc 0.")
    assert main(["--log-level", "debug", "files", "list"]) == 0
    assert logging.getLogger("rotorloc").level == logging.DEBUG


def _parsers(parser):
    yield parser
    for action in parser._actions:
        if action.choices and isinstance(action.choices, dict):
            for child in action.choices.values():
                yield from _parsers(child)


def test_every_option_with_a_default_shows_it_in_help():
    missing = []
    for parser in _parsers(build_parser()):
        formatter = parser._get_formatter()
        for action in parser._actions:
            nothing = action.default is None or action.default is False or action.default in ([], "==SUPPRESS==")
            if not action.option_strings or nothing:
                continue
            if "default" not in formatter._get_help_string(action):
                missing.append(f"{parser.prog} {action.option_strings[0]}")
    assert missing == []
    helps = {p.prog: " ".join(p.format_help().split()) for p in _parsers(build_parser())}
    assert "positions per side (default: 63)" in helps["rotorloc sim dataset"]
    assert "FC clock drift vs world time (ppm) (default: 0.0)" in helps["rotorloc mock-fc"]


def test_eval_prints_the_table_then_where_it_wrote_it(tmp_path, capsys):
    from rotorloc.models.eval_cli import print_outputs

    (tmp_path / "t.md").write_text("| estimator | rms |\n|---|---|\n| ml | 0.7 cm |\n")
    (tmp_path / "t_full.md").write_text("long")
    print_outputs([tmp_path / "t.json", tmp_path / "t.md", tmp_path / "t_full.md"])
    out = capsys.readouterr().out
    assert out.startswith("| estimator | rms |") and "long" not in out
    assert out.rstrip().endswith(f"wrote {tmp_path / 't_full.md'}")


def test_train_ends_with_a_readable_summary(tmp_path):
    from rotorloc.models.train_cli import format_metrics

    (tmp_path / "plan.json").write_text("{}")
    text = format_metrics(
        "tiny",
        str(tmp_path),
        {"epoch": 7, "stage": "aggregate", "val_rms_m": 0.4123, "val_rms_rel": 0.1313, "seconds": 1.5},
    )
    lines = text.splitlines()
    assert lines[0] == f"trained tiny → {tmp_path} (epoch 7, stage aggregate)"
    assert lines[1].split() == [
        "validation",
        "RMS",
        "error",
        "41.23",
        "cm",
        "(13.1",
        "%",
        "of",
        "the",
        "position",
        "grid",
        "span)",
    ]
    assert "{" not in text


def test_text_logs_show_the_structured_fields():
    from rotorloc.companion.logs import TextFormatter

    record = logging.LogRecord("rotorloc.daemon", logging.INFO, __file__, 1, "health", None, None)
    record.fields = {"link": True, "windows": 3}
    assert TextFormatter().format(record).endswith("INFO rotorloc.daemon: health link=True windows=3")
