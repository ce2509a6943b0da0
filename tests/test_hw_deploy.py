"""``prs3 deploy`` end to end on the emulated cards: the walkthrough's rehearsal lands the
platform; a dry run refuses to start unless the amplifiers are confirmed disabled."""

from __future__ import annotations

import csv

import pytest

from hw_bridge.cards import last_dac_codes
from hw_bridge.ports import journal_from_csv
from hw_bridge.stopping import largest_speed
from prs3_cli.main import main
from prs3_env.robot.params import RobotParams

P = RobotParams.default()


@pytest.mark.slow
def test_deploy_rehearsal_rises_from_the_stops_runs_and_lands(tmp_path, capsys):
    journal, log = tmp_path / "journal.csv", tmp_path / "log.csv"
    code = main(["deploy", "--policy", "paden_panja", "--backend", "emulated", "--duration",
                 "1.0", "--rise-speed", "0.02", "--log", str(log), "--journal", str(journal)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "100 under the policy: completed" in out and "landed on the lower stops" in out
    with open(log) as fh:
        rows = list(csv.DictReader(fh))
    modes = [r["mode"] for r in rows]
    assert modes[0] == "rise" and modes.count("run") == 100 and modes[-1] == "stop"
    stop = [r for r in rows if r["mode"] == "stop"]
    # after the brake's two periods (its first command reaches the DAC a computation late)
    t = [float(r["t"]) for r in stop][2:]
    q = [[float(r[f"q{i}"]) for i in range(3)] for r in stop][2:]
    assert largest_speed(t, q) < 0.03 and max(q[-1]) < P.slider_min + 0.5e-3
    entries = journal_from_csv(journal)
    assert last_dac_codes(entries) == {0: 0x800, 1: 0x800, 2: 0x800, 3: 0x800}
    # immediate mode, and never the synchronized strobe
    assert not any(e.card == "pci1720" and e.offset == 0x09 for e in entries)


def test_dry_run_refuses_to_start_unless_the_amplifiers_are_confirmed_disabled(
        tmp_path, capsys, monkeypatch):
    args = ["deploy", "--policy", "pd_g", "--backend", "emulated", "--duration", "0.3",
            "--dry-run", "--journal", str(tmp_path / "j.csv")]
    assert main([*args, "--yes"]) == 1
    assert "--amplifiers-disabled" in capsys.readouterr().err
    answers = iter(["yes"])
    monkeypatch.setattr("builtins.input", lambda prompt: next(answers))
    assert main(args) == 1  # "yes" is not "disabled"
    assert not (tmp_path / "j.csv").exists()
    assert main([*args, "--amplifiers-disabled", "--in-process"]) == 0
    entries = journal_from_csv(tmp_path / "j.csv")
    assert {(e.offset, e.value) for e in entries if e.card == "pci1720" and e.offset < 8} <= {
        (2 * n, 0x00) for n in range(4)} | {(2 * n + 1, 0x08) for n in range(4)}


@pytest.mark.parametrize("option, value, words", [("--lower-speed", "0.05", "lower_speed"),
                                                  ("--max-volts", "-1", "max_volts")])
def test_deploy_names_a_bad_setting(option, value, words, capsys):
    assert main(["deploy", "--policy", "pd_g", option, value]) == 2
    assert words in capsys.readouterr().err


def test_timing_only_is_for_the_emulator_and_long_references_follow_the_duration(capsys):
    from hw_bridge.backends import PortBackend
    from hw_bridge.loop import run
    from prs3_cli.deploy import reference_of
    from prs3_env.references.presets import hold_home

    assert main(["deploy", "--policy", "pd_g", "--backend", "devport", "--pci-resource",
                 "x", "--timing-only", "--force", "--yes"]) == 2
    assert "--timing-only is for the emulator" in capsys.readouterr().err
    with pytest.raises(ValueError, match="never the real cards"):
        run(None, PortBackend.__new__(PortBackend), hold_home(P), timing_stops=False)
    assert reference_of("tracking", P, 600.0).duration == 600.0
    assert reference_of("tracking", P, 5.0).duration == 10.0
    assert reference_of("hold", P, 600.0).duration == 600.0


def test_the_emulator_moves_the_robot_as_built_and_refuses_another_drawing(tmp_path):
    """By default the emulated cards move the bundled robot as built when the bridge knows the
    bundled drawing; a robot file of another drawing is refused, naming the field."""
    from prs3_cli.common import emulated_robot
    from prs3_env.robot.params import RobotParams

    drawing = RobotParams.default()
    built = emulated_robot(None, drawing)
    assert built.is_as_built and built.design() == drawing
    assert built.dry_friction_factor != (1.0, 1.0, 1.0)
    other = drawing.replace(platform_mass=drawing.platform_mass * 1.1)
    assert emulated_robot(None, other) is other           # a robot file of one's own: as given
    path = tmp_path / "other.toml"
    path.write_text(other.to_toml_string())
    with pytest.raises(ValueError, match=r"--emulated-robot .*platform_mass"):
        emulated_robot(str(path), drawing)
    same = tmp_path / "drawing.toml"
    same.write_text(drawing.to_toml_string())
    assert emulated_robot(str(same), drawing) == drawing


@pytest.mark.slow
def test_deploy_plans_its_sensing_stop_on_the_commissioned_friction(tmp_path, capsys):
    """With the hardware file of `prs3 commission`, deploy plans the sensing stop on each
    slider's friction as the jog measured it on the robot as built (0.84 and 1.33 times the
    robot file's on sliders 1 and 2)."""
    assert main(["commission", "--out", str(tmp_path / "hw.toml")]) == 0
    capsys.readouterr()
    code = main(["deploy", "--policy", "paden_panja", "--backend", "emulated", "--duration",
                 "0.3", "--start", "pose", "--hardware", str(tmp_path / "hw.toml")])
    out = capsys.readouterr().out
    assert code == 0, out
    line = next(x for x in out.splitlines() if "friction as commissioned" in x)
    scales = [float(x) for x in line.split(": ")[-1].split(" times")[0].split(", ")]
    assert scales[1] < 0.9 < 1.1 < scales[2], scales
