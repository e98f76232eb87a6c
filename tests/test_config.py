"""Bad configuration is refused with one line that names the field."""

import argparse
import copy
import importlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from heli_hil.config import CONFIG_DIR, DEFAULT_CONFIG, ConfigError, load_config, validate_config
from heli_hil.controllers.registry import make_controller
from heli_hil.controllers.weights import load_weights


def write(tmp_path, data):
    path = tmp_path / "user.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def defaults():
    return yaml.safe_load(DEFAULT_CONFIG.read_text())


def test_missing_key_is_named():
    data = defaults()
    del data["controllers"]["ipd"]["kd"]
    with pytest.raises(ConfigError, match=r"controllers\.ipd\.kd: Field required"):
        validate_config(data, CONFIG_DIR)


def test_wrong_type_is_named(tmp_path):
    path = write(tmp_path, {"controllers": {"ipd": {"alpha": "fast"}}})
    with pytest.raises(ConfigError, match=r"controllers\.ipd\.alpha") as exc:
        load_config(path)
    assert "\n" not in str(exc.value) and str(path) in str(exc.value)


def test_misspelt_key_is_named(tmp_path):
    path = write(tmp_path, {"run": {"perod_s": 0.001}})
    with pytest.raises(ConfigError, match=r"run\.perod_s: unknown key \(did you mean period_s\?\)"):
        load_config(path)


@pytest.mark.parametrize(
    ("over", "message"),
    [
        ({"run": {"duraton_s": 10}}, "run.duraton_s: unknown key (did you mean duration_s?)"),
        ({"controllers": {"ipd": {"kpp": [1, 2]}}}, "ipd.kpp: unknown key (did you mean kp?)"),
        ({"bogus": 1}, "bogus: unknown key (known: run, rig, safety,"),
        ({"controllers": {"ipd": {"kp": 3}}}, "ipd.kp: expected a list of 2 numbers, got 3"),
        ({"controllers": {"ipd": {"kd": [1, 2, 3]}}}, "kd: expected a list of 2 numbers, got [1,"),
        ({"excite": {"band_hz": 0.5}}, "excite.band_hz: expected a list of 2 numbers, got 0.5"),
        ({"scenarios": {"x": {"plant": {"m_heli": "x"}}}}, "m_heli: expected a number, got 'x'"),
        ({"run": {"seed": 1.5}}, "run.seed: expected a whole number, got 1.5"),
        ({"telemetry": {"enabled": "maybe"}}, "enabled: expected true or false, got 'maybe'"),
        ({"experiment": {"start": "sky"}}, "start: expected one of rest, reference, got 'sky'"),
        ({"rig": {"amplifier": {"yaw": {"gain": 7}}}}, "gain: expected one of 1, 3, 5, got 7"),
        ({"experiment": {"seeds": 3}}, "experiment.seeds: expected a list, got 3"),
        ({"lab": {"router": 5}}, "lab.router: expected a string, got 5"),
    ],
)  # fmt: skip
def test_a_mistake_is_said_in_the_configs_words(over, message):
    """An unknown key suggests the nearest known ones; a value of the wrong kind says
    what the field takes (from its type), on one line."""
    with pytest.raises(ConfigError) as exc:
        load_config(overrides=over)
    assert message in str(exc.value) and "\n" not in str(exc.value), exc.value


def test_clamp_above_amplifier_is_refused(tmp_path):
    path = write(tmp_path, {"safety": {"max_motor_volts": [30.0, 15.0]}})
    with pytest.raises(ConfigError, match="never raised"):
        load_config(path)


def test_zero_alpha_refused(tmp_path):
    with pytest.raises(ConfigError, match="alpha must be non-zero"):
        load_config(write(tmp_path, {"controllers": {"ipd": {"alpha": [0.0, 16.0]}}}))


def test_unknown_controller_and_scenario(cfg):
    with pytest.raises(ConfigError, match=r"unknown controller 'pid'.*lqr, oflc"):
        make_controller("pid", cfg)
    with pytest.raises(ConfigError, match="unknown scenario 'windy'"):
        cfg.scenario("windy")


def test_unreadable_and_malformed_files(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("run: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(bad)
    binary = tmp_path / "g.yaml"  # a config or a weights file that is not text at all
    binary.write_bytes(bytes(range(128, 256)))
    for read in (load_config, load_weights):
        with pytest.raises(ConfigError, match=r"g\.yaml: not a text file"):
            read(binary)


def test_override_merges_key_by_key(tmp_path):
    cfg = load_config(write(tmp_path, {"controllers": {"ipd": {"alpha": [20.0, 16.0]}}}))
    assert cfg.controllers.ipd.alpha == (20.0, 16.0)
    assert cfg.controllers.ipd.kp == (3.1623, 3.1623)


def test_bad_weights_file_is_refused(tmp_path, cfg):
    w = tmp_path / "w.yaml"
    doc = yaml.safe_load((CONFIG_DIR / "weights" / "paper_w13.yaml").read_text())
    broken = copy.deepcopy(doc)
    broken["w_u"][1] = broken["w_u"][1][:5]
    w.write_text(yaml.safe_dump(broken))
    with pytest.raises(ConfigError, match="w_u must be 2 rows of 6"):
        make_controller("ipd_mfdc", cfg.updated({"controllers": {"ipd_mfdc": {"weights": w}}}))
    broken = copy.deepcopy(doc)
    broken["format"] = "something/2"
    w.write_text(yaml.safe_dump(broken))
    with pytest.raises(ConfigError, match="format must be"):
        make_controller("ipd_mfdc", cfg.updated({"controllers": {"ipd_mfdc": {"weights": w}}}))


def test_relative_paths_keep_the_folder_of_the_file_that_wrote_them(tmp_path):
    user = tmp_path / "mine.yaml"
    user.write_text("run: {seed: 3}\n")
    cfg = load_config(user)  # the default's weights path is not re-rooted in tmp_path
    assert cfg.resolve(cfg.controllers.ipd_mfdc.weights) == CONFIG_DIR / "weights/learned_sim.yaml"
    (tmp_path / "w").mkdir()
    user.write_text("controllers: {ipd_mfdc: {weights: w/x.yaml}}\n")
    cfg = load_config(user)
    assert cfg.resolve(cfg.controllers.ipd_mfdc.weights) == tmp_path / "w/x.yaml"


@pytest.mark.parametrize(
    ("over", "message"),
    [
        # ratings come from the named amplifier model, never from a free number
        (
            {"rig": {"amplifier": {"pitch": {"max_motor_volts": 48.0}}}},
            "max_motor_volts: unknown key",
        ),
        ({"rig": {"amplifier": {"pitch": {"model": "UPM-48-10"}}}}, "rig.amplifier.pitch.model"),
        ({"rig": {"amplifier": {"yaw": {"gain": 7}}}}, "rig.amplifier.yaw.gain"),
        ({"safety": {"max_motor_volts": [48.0, 15.0]}}, "above the UPM-24-05's rating of 24"),
        ({"safety": {"max_motor_volts": [".inf", 15.0]}}, "finite number"),
        ({"controllers": {"ipd": {"kp": [".nan", 3.0]}}}, "finite number"),
        # the period: sane bounds, and well inside the amplifier watchdog
        ({"run": {"period_s": 0.1}}, "run.period_s: Input should be less than or equal to 0.02"),
        ({"run": {"period_s": 1e-7}}, "run.period_s: Input should be greater than or equal"),
        ({"device": {"watchdog_timeout_s": 0.01}}, "watchdog must outlast 3 periods"),
        ({"device": {"session_lease_s": 0.5}}, "session_lease_s must be longer than both"),
        # a command acts within the period of its sample (offline transport delay)
        (
            {"scenarios": {"slow": {"transport_delay_s": 0.004, "transport_jitter_s": 0.001}}},
            "scenarios.slow: transport_delay_s + transport_jitter_s (0.005 s) must stay under",
        ),
    ],
)
def test_config_holes_against_physics_are_closed(tmp_path, over, message):
    text = yaml.safe_dump(over).replace("'.inf'", ".inf").replace("'.nan'", ".nan")
    path = tmp_path / "user.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match="config") as exc:
        load_config(path)
    assert message in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.parametrize(
    "argv",
    [
        ["--duration", "1", "run", "--controller", "ipd", "--out", "/proc/nope"],
        ["paper", "--out", "/proc/nope"],
    ],
)
def test_an_output_folder_that_cannot_be_written_is_refused_before_any_run(argv, capsys):
    from heli_hil.tools import experiment

    assert experiment.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert (
        err == "heli-experiment: error: --out /proc/nope: cannot write (No such file or directory)"
    )


def test_every_user_facing_error_has_one_root():
    """python-can's model: one error root that every console script catches."""
    from heli_hil.backends.base import BackendError
    from heli_hil.bus import BusError
    from heli_hil.console import OutputError
    from heli_hil.device_sim.board import BoardError
    from heli_hil.device_sim.faults import FaultError
    from heli_hil.errors import HeliError
    from heli_hil.protocol.codec import FrameError
    from heli_hil.safety import SafetyFault
    from heli_hil.telemetry import TelemetryError
    from heli_hil.tools.irl import TrainingError
    from heli_hil.tools.mfdc_data import DataError
    from heli_hil.tools.recording import RecordingError

    for cls in (ConfigError, BackendError, BusError, OutputError, BoardError, FaultError,
                FrameError, SafetyFault, TelemetryError, TrainingError, DataError,
                RecordingError):  # fmt: skip
        assert issubclass(cls, HeliError), cls
    assert issubclass(ConfigError, ValueError)  # and still what callers caught before


def test_flags_reach_the_config_by_one_path_over_the_file(tmp_path, capsys):
    """heli_hil.commandline: defaults < --config file < flags, a flag not given leaves
    the key alone; the same help text for --config in every script."""
    from heli_hil.commandline import CONFIG_HELP, config_from, flag_overrides
    from heli_hil.tools import experiment

    assert flag_overrides({"run.period_s": 0.002, "service.rig": None, "run.seed": 3}) == {
        "run": {"period_s": 0.002, "seed": 3}
    }
    f = tmp_path / "c.yaml"
    f.write_text("experiment: {start: rest, settle_s: 2.0}\nrun: {seed: 5}\n")
    cfg = config_from(f, {"experiment.start": "reference", "experiment.direction": None})
    assert cfg.experiment.start == "reference"  # the flag over the file
    assert cfg.experiment.settle_s == 2.0 and cfg.run.seed == 5  # the file over defaults
    assert cfg.experiment.direction == load_config().experiment.direction  # not given
    argv = ["--config", str(f), "--duration", "1", "--jobs", "1", "run", "--controller", "lqr"]
    assert experiment.main(argv) == 0
    assert "started at rest on the stop" in " ".join(capsys.readouterr().out.split())
    assert experiment.main([*argv, "--start", "reference"]) == 0
    assert "on the reference after 2 s" in " ".join(capsys.readouterr().out.split())
    for prog in ("heli_hil", "heli_hil.tools.experiment", "heli_hil.tools.train_mfdc",
                 "heli_hil.tools.collect_mfdc", "heli_hil.device_sim"):  # fmt: skip
        out = subprocess.run([sys.executable, "-m", prog, "--help"], capture_output=True,
                             text=True, timeout=60, check=True).stdout  # fmt: skip
        assert " ".join(CONFIG_HELP.split()) in " ".join(out.split()), prog


def test_duration_and_weights_flags_are_config_keys(tmp_path, monkeypatch):
    """--duration and --weights set run.duration_s (mfdc.collect.duration_s with --probe)
    and controllers.ipd_mfdc.weights, over a file that sets them too; a relative
    --weights means the caller's folder, not the config file's."""
    from heli_hil import cli
    from heli_hil.commandline import config_from

    f = tmp_path / "c.yaml"
    f.write_text("run: {duration_s: 7}\nmfdc: {collect: {duration_s: 9}}\n"
                 "controllers: {ipd_mfdc: {weights: elsewhere.yaml}}\n")  # fmt: skip
    (tmp_path / "mine.yaml").write_text("")  # --weights must name a file
    monkeypatch.chdir(tmp_path)

    def cfg_of(*argv: str):
        args = cli.parser().parse_args(["--config", str(f), *argv])
        return config_from(args.config, cli.flags(args))

    assert cfg_of().run.duration_s == 7.0  # the file over the default
    mine = cfg_of("--duration", "3", "--weights", "mine.yaml")
    assert mine.run.duration_s == 3.0 and mine.mfdc.collect.duration_s == 9.0
    assert mine.resolve(mine.controllers.ipd_mfdc.weights) == tmp_path / "mine.yaml"
    probe = cfg_of("--probe", "--duration", "4")
    assert probe.mfdc.collect.duration_s == 4.0 and probe.run.duration_s == 7.0


def test_a_command_line_mistake_is_one_line_in_every_script():
    for prog, *argv in (["heli_hil"], ["heli_hil.tools.experiment", "run"],
                        ["heli_hil.tools.demo"], ["heli_hil.tools.telemetry_cli", "echo"],
                        ["heli_hil.device_sim", "--bus", "virtual"]):  # fmt: skip
        proc = subprocess.run([sys.executable, "-m", prog, *argv, "--no-such-flag"],
                              capture_output=True, text=True, timeout=60)  # fmt: skip
        assert proc.returncode == 2, prog
        assert len(proc.stderr.strip().splitlines()) == 1, (prog, proc.stderr)
        assert "--no-such-flag" in proc.stderr and "--help" in proc.stderr, prog
        assert "starting" not in proc.stdout, prog  # heli-demo started no device


@pytest.mark.parametrize(
    ("argv", "says"),
    [(["--controller", "ipdd"], "unknown controller 'ipdd'"),
     (["--reference", "circel"], "circel"),
     (["--scenario", "wron"], "unknown scenario 'wron'"),
     (["--config", "BAD"], "run.duraton_s")],
)  # fmt: skip
def test_heli_demo_refuses_what_heli_hil_would_before_it_starts_a_device(tmp_path, argv, says):
    """A misspelt controller, reference or scenario, or a config heli-hil refuses: one
    line, exit 2, and no device started (it printed that it started heli-devsim and
    flew, and only heli-hil refused)."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("run:\n  duraton_s: 10\n")
    argv = [str(bad) if a == "BAD" else a for a in argv]
    proc = subprocess.run([sys.executable, "-m", "heli_hil.tools.demo", *argv],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2 and proc.stdout == "", proc.stdout
    assert len(proc.stderr.strip().splitlines()) == 1 and says in proc.stderr, proc.stderr


def _console_scripts() -> dict[str, str]:
    import tomllib

    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    return tomllib.loads(pyproject.read_text())["project"]["scripts"]


# each argv's stdout and exit code from one process: the script's imports (1-2 s here)
# are paid once, not once an argv
HELPS = """
import contextlib, io, json, sys
from {module} import {func} as main
done = []
for argv in json.loads(sys.argv[1]):
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    done.append((code, out.getvalue()))
print(json.dumps(done))
"""


def _helps(target: str, *argvs: list[str], env: dict[str, str] | None = None) -> list[str]:
    """What the console script `target` prints for each argv (a --help), each asserted
    to exit 0."""
    module, func = target.split(":")
    proc = subprocess.run(
        [sys.executable, "-c", HELPS.format(module=module, func=func), json.dumps(argvs)],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, (target, argvs, proc.stderr)
    done = json.loads(proc.stdout)
    for argv, (code, _) in zip(argvs, done, strict=True):
        assert code in (0, None), (target, argv, code, proc.stderr)
    return [text for _, text in done]


def _description(text: str) -> str:
    """What a --help says the command does: the paragraph after the usage lines."""
    paragraphs = [p for p in text.split("\n\n") if p.strip()]
    body = next(p for p in paragraphs[1:] if not p.lstrip().startswith(("usage", "  ")))
    return " ".join(body.split())


@pytest.mark.parametrize("script", sorted(_console_scripts()))
def test_every_console_scripts_help_is_whole_sentences(script):
    """Every console script (and each of its subcommands) says what it does in whole
    sentences: the first paragraph of its module's docstring, never cut mid-sentence."""
    target = _console_scripts()[script]
    (text,) = _helps(target, ["--help"])
    helps = {"": text}
    # subcommands: argparse's `{a,b} ...`, or an epilog's `SCRIPT {a,b}`
    subs = [sub for choices in re.findall(rf"\{{([\w,-]+)\}} \.\.\.|{script} \{{([\w,-]+)\}}", text)
            for sub in "".join(choices).split(",")]  # fmt: skip
    if subs:
        helps |= zip(subs, _helps(target, *([sub, "--help"] for sub in subs)), strict=True)
    for sub, out in helps.items():
        description = _description(out)
        assert description.endswith((".", ")")), (script, sub, description)
        assert len(description.split()) >= 5, (script, sub, description)


class _Built(Exception):
    """Raised instead of parsing: carries the parser a script's main built."""


def _names(target: str, argv: list[str], monkeypatch) -> tuple[list[str], list[str]]:
    """The long option names and the argparse subcommands of the parser that a console
    script's main builds for `argv`, taken from the parser, not from its help."""
    from heli_hil.commandline import Parser

    def built(self, *args, **kwargs):
        raise _Built(self)

    module, func = target.split(":")
    with monkeypatch.context() as m:
        m.setattr(Parser, "parse_known_args", built)
        with pytest.raises(_Built) as caught:
            getattr(importlib.import_module(module), func)(argv)
    parser = caught.value.args[0]
    options = [o for a in parser._actions for o in a.option_strings if o.startswith("--")]
    subs = [n for a in parser._actions if isinstance(a, argparse._SubParsersAction)
            for n in a.choices]  # fmt: skip
    return options, subs


@pytest.mark.parametrize("script", sorted(_console_scripts()))
def test_no_name_is_split_at_a_hyphen_in_an_80_column_help(script, monkeypatch):
    """At 80 columns, every console script's help (and each subcommand's) shows every
    subcommand and option name whole, on one line, where a search for it finds it:
    `clear-faults`, never `clear-` and `faults` on the next line."""
    from heli_hil.device_sim.cli import CONTROL_OPS

    target = _console_scripts()[script]
    env = {**os.environ, "COLUMNS": "80"}
    extra = {"heli-devsim": [*CONTROL_OPS, "quanser"]}.get(script, [])  # in its epilog
    options, subs = _names(target, ["--help"], monkeypatch)
    pending = [([], [*options, *subs, *extra])]
    pending += [([sub], _names(target, [sub, "--help"], monkeypatch)[0]) for sub in subs + extra]
    texts = _helps(target, *([*argv, "--help"] for argv, _ in pending), env=env)
    for (argv, names), text in zip(pending, texts, strict=True):
        assert not re.search(r"\w-\n", text), (script, argv, text)
        for name in names:
            assert re.search(rf"(?<![\w-]){re.escape(name)}(?![\w-])", text), (script, argv, name)
