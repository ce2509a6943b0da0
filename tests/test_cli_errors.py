"""Every command with a typo in a name-like argument: one line on stderr that names the
argument and the closest valid name, exit code 2, no traceback, nothing run."""

from __future__ import annotations

import pytest

from prs3_cli.main import main

CASES = [  # (arguments, words the one line must hold)
    (["train", "--algo", "ppo", "--timesteps", "100", "--env", "PRS3-Trak-v0"],
     ["prs3 train: env_id 'PRS3-Trak-v0'", "did you mean 'PRS3-Track-v0'?"]),
    (["train", "--algo", "ppo", "--timesteps", "100", "--env", "CartPole-v1"],
     ["env_id 'CartPole-v1' is not one of the kit's environments"]),
    (["train", "--algo", "sac", "--timesteps", "100", "--residual", "paden_panj"],
     ["prs3 train: residual 'paden_panj'", "did you mean 'paden_panja'?"]),
    (["compare", "--controllers", "pd_g", "pid_", "--out", "{tmp}"],
     ["prs3 compare: unknown controllers 'pid_' (did you mean 'pid'?)"]),
    (["compare", "--agent", "{tmp}/missing.zip", "--out", "{tmp}"],
     ["prs3 compare: --agent {tmp}/missing.zip: no agent file at {tmp}/missing.zip"]),
    (["compare", "--nominal", "--agent", "{tmp}/missing.zip", "--out", "{tmp}"],
     ["prs3 compare: --agent {tmp}/missing.zip: no agent file"]),
    (["compare", "--agent", "{tmp}/junk.zip", "--out", "{tmp}"],
     ["--agent {tmp}/junk.zip: {tmp}/junk.zip is not a prs3 agent file"]),
    (["tune", "--controllers", "slotin_li", "--out", "{tmp}/gains.toml"],
     ["prs3 tune: unknown controllers 'slotin_li' (did you mean 'slotine_li'?)"]),
    (["deploy", "--policy", "paden_panj", "--duration", "1"],
     ["prs3 deploy: --policy paden_panj: unknown policy 'paden_panj'"]),
    (["deploy", "--policy", "pd_g", "--gains", "{tmp}/missing.toml", "--duration", "1"],
     ["prs3 deploy: --gains {tmp}/missing.toml: unknown gain set", "nor a gain file"]),
    (["deploy", "--policy", "{tmp}/junk.zip", "--gains", "hand", "--duration", "1"],
     ["prs3 deploy: --gains hand: gains are a baseline's"]),
    (["compare", "--gains", "{tmp}/missing.toml", "--out", "{tmp}"],
     ["prs3 compare: unknown gain set '{tmp}/missing.toml'"]),
    (["compare", "--gains", "hand", "--out", "{tmp}"],
     ["prs3 compare: --gains hand: baselines/gains_hand.toml records no tuning of "
      "paden_panja", "pass --no-common-gains"]),
    (["robot", "--robot", "{tmp}/missing.toml"],
     ["prs3: invalid robot file: robot file: cannot read {tmp}/missing.toml"]),
]


@pytest.mark.parametrize("argv, words", CASES,
                         ids=[" ".join(c[0]).replace("{tmp}/", "")[:60] for c in CASES])
def test_a_typo_is_one_line_and_exit_2(argv, words, tmp_path, capsys):
    (tmp_path / "junk.zip").write_text("not a zip")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    for w in words:
        assert w.replace("{tmp}", str(tmp_path)) in err, (w, err)
    assert "episodes" not in captured.out      # nothing ran before the refusal
    assert sorted(p.name for p in tmp_path.iterdir()) == ["junk.zip"]   # nor wrote


def test_every_commands_help_names_its_defaults():
    """``prs3 COMMAND --help`` names the default of every option that has one (a flag's
    absence and a required option's have none worth naming)."""
    import argparse

    from prs3_cli.main import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    checked = 0
    for name, command in sub.choices.items():
        formatter = command._get_formatter()
        for action in command._actions:
            d = action.default
            if (not action.option_strings or action.required or d is None or d is False
                    or d == argparse.SUPPRESS):
                continue
            shown = command.format_help()
            assert "default" in formatter._get_help_string(action), (name, action.dest)
            assert "(default: None)" not in shown, name
            checked += 1
    assert checked >= 40  # 50 options with a default across the ten commands
