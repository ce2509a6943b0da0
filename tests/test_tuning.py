"""One tuning procedure for every law, and the gain sets it writes."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

import baselines
from baselines.gains import derive_gains, gain_provenance, load_gains
from experiments.tuning import GainCandidate, TuneSettings, gains_file, tune
from prs3_env.robot.params import RobotParams

ROBOT = RobotParams.default()


def equivalent_pd(law: str, gains: dict[str, float]) -> tuple[float, float]:
    """A law's nominal stiffness [N/m] and damping [N s/m] on the slider mass M0."""
    m0 = ROBOT.slider_effective_mass
    if law.startswith("inverse_dynamics"):
        return m0 * gains["kp"], m0 * gains["kd"]
    if law == "slotine_li":
        return gains["kd"] * gains["lambda"], gains["kd"]
    if law == "sadegh_horowitz":
        return gains["kp"] + gains["kd"] * gains["lambda"], gains["kd"]
    return gains["kp"], gains["kd"]


@pytest.mark.parametrize("law", baselines.NAMES)
def test_one_rule_gives_every_law_the_same_error_dynamics(law):
    """At equal (w, zeta) every law has stiffness M0 w^2 and damping 2 zeta w M0."""
    omega, zeta = 23.0, 0.8
    kp, kd = equivalent_pd(law, derive_gains(law, ROBOT, omega, zeta))
    m0 = ROBOT.slider_effective_mass
    assert kp == pytest.approx(m0 * omega**2, rel=1e-12)
    assert kd == pytest.approx(2 * zeta * omega * m0, rel=1e-12)


@pytest.mark.parametrize("law", baselines.NAMES)
def test_every_tuned_gain_comes_from_the_procedure_with_its_provenance(law):
    """No gain of the tuned set is bookkeeping: each is the rule at the (w, zeta) the search
    chose, recorded with the objective of every candidate tried."""
    prov = gain_provenance(law)
    assert prov["command"].startswith("prs3 tune")
    assert load_gains(law) == pytest.approx(derive_gains(law, ROBOT, prov["omega"],
                                                         prov["zeta"]), rel=1e-12)
    tried = [tuple(t) for t in prov["tried"]]
    objectives = dict(zip(tried, prov["objectives"], strict=True))
    chosen = (pytest.approx(prov["omega"], rel=1e-5), prov["zeta"])
    best = min(objectives, key=lambda k: (objectives[k], k[0]))
    assert best == chosen
    assert objectives[best] == pytest.approx(prov["objective"], rel=1e-5)


def test_the_hand_set_stays_available():
    hand = load_gains("sadegh_horowitz", "hand")
    assert hand["kp"] == 19000.0
    ctl = baselines.make("pd_g", gains="hand")
    assert ctl.gains["kp"] == 38000.0
    with pytest.raises(KeyError, match="gain set"):
        load_gains("pd_g", "mine")


@pytest.mark.slow
def test_a_small_search_picks_the_least_objective_and_writes_a_loadable_file(tmp_path):
    settings = TuneSettings(conditions=1, references=1, duration=2.5,
                            omega_grid=(12.0, 30.0, 90.0), zeta_grid=(0.7,))
    tunings = tune(["paden_panja"], settings, workers=1)
    t = tunings["paden_panja"]
    assert len(t.objectives) == 4          # three bandwidths at zeta 1, one more zeta
    # 90 rad/s with the loop's delay is not robust: it fails or costs far more
    assert t.objectives[(90.0, 1.0)] > 2 * min(t.objectives.values())
    omega, zeta = t.best()
    assert t.objectives[(omega, zeta)] == min(t.objectives.values())
    text = gains_file(tunings, settings, "prs3 tune --test")
    doc = tomllib.loads(text)
    assert doc["paden_panja"] == pytest.approx(derive_gains("paden_panja", ROBOT, omega, zeta))
    assert doc["provenance"]["paden_panja"]["command"] == "prs3 tune --test"
    # the file's objectives are the search's
    got = dict(zip((tuple(x) for x in doc["provenance"]["paden_panja"]["tried"]),
                   doc["provenance"]["paden_panja"]["objectives"], strict=True))
    for (w, z), v in t.objectives.items():
        key = next(k for k in got if math.isclose(k[0], w, rel_tol=1e-5) and k[1] == z)
        assert got[key] == pytest.approx(v, rel=1e-5) or (math.isinf(v) and math.isinf(got[key]))
    cand = GainCandidate("paden_panja", omega, zeta)
    assert cand(ROBOT, None).gains == pytest.approx(doc["paden_panja"])
    assert np.isfinite(t.objectives[(omega, zeta)])
    # the file a search writes is a gain set: baselines.make reads it back, by its path
    path = tmp_path / "gains.toml"
    path.write_text(text)
    assert baselines.make("paden_panja", gains=path).gains == pytest.approx(doc["paden_panja"])
    assert gain_provenance("paden_panja", str(path))["omega"] == pytest.approx(omega)


def test_a_gain_file_is_a_gain_set_by_its_path(tmp_path):
    """``gains=PATH`` reads the file as the named sets are read; a law it lacks, a missing file
    and a file that is not TOML are errors that name the file."""
    path = tmp_path / "mine.toml"
    path.write_text("[pd_g]\nkp = 30000.0\nkd = 1500.0\n")
    ctl = baselines.make("pd_g", gains=path)
    assert (ctl.gains["kp"], ctl.gains["kd"]) == (30000.0, 1500.0)
    assert baselines.make("pd_g", gains=str(path)).gains == ctl.gains
    # the same numbers as the named set they copy
    hand = tmp_path / "hand.toml"
    hand.write_text(tomllib_dump(load_gains(gain_set="hand")))
    for law in baselines.NAMES:
        assert baselines.make(law, gains=hand).gains == baselines.make(law, gains="hand").gains
    with pytest.raises(KeyError, match=f"no gains for controller 'pid' in {path}"):
        baselines.make("pid", gains=path)
    with pytest.raises(KeyError, match="neither a set's name"):
        load_gains("pd_g", tmp_path / "missing.toml")
    (tmp_path / "bad.toml").write_text("[pd_g\n")
    with pytest.raises(ValueError, match="bad.toml: not a readable TOML file"):
        load_gains("pd_g", tmp_path / "bad.toml")
    # the harness's picklable form keeps the law's name in the tables
    spec = baselines.WithGains("pd_g", str(path))
    assert spec.__name__ == "pd_g" and spec(ROBOT).gains == ctl.gains
    with pytest.raises(KeyError, match="unknown controller 'pd_gg'"):
        baselines.WithGains("pd_gg", str(path))


def tomllib_dump(doc: dict) -> str:
    """A gain set's tables as TOML (numbers only)."""
    return "".join(f"[{law}]\n" + "".join(f"{k} = {v!r}\n" for k, v in gains.items())
                   for law, gains in doc.items())
