"""The run log: exact file round trips, SI conversions against the sensor model, clear errors,
and the zero-phase differentiation the identification relies on."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from prs3_env.robot import sensors
from prs3_env.robot.params import RobotParams
from prs3_env.robot.run_log import CSV_COLUMNS, RUN_LOG_SCHEMA, RunLog, RunLogError

P = RobotParams.default()
Q_OFFSET = np.array([0.1012345, 0.0998765, 0.1003333])  # slider positions at the homing reset [m]
N = 300  # 3 s at 10 ms


def _signals(n: int = N) -> tuple[np.ndarray, np.ndarray]:
    """A smooth synthetic slider trajectory [m] and command voltages [V] (some beyond +-10 V)."""
    t = np.arange(n) * P.control_period
    phase = np.array([0.0, 2.0, 4.0])
    q = 0.175 + 0.03 * np.sin(2 * np.pi * 0.7 * t[:, None] + phase) + 0.01 * t[:, None]
    volts = 12.0 * np.sin(2 * np.pi * 1.3 * t[:, None] + phase) + 0.095
    return q, volts


def _log(n: int = N, **extra: str | float | int) -> RunLog:
    q, volts = _signals(n)
    counts = sensors.position_to_counts(P, q, Q_OFFSET)
    codes = sensors.volts_to_dac_code(P, volts)
    return RunLog.from_signals(P, Q_OFFSET, counts, codes, P.file_hash(), "simulation",
                               "synthetic sines, with a comma, and a\nnewline",
                               extra or {"excitation": "3 sines 0.7 Hz", "seed": 7, "amp": 0.03})


def _kwargs(log: RunLog) -> dict:
    return dict(period=log.period, counts=log.counts, dac_codes=log.dac_codes,
                q_offset=log.q_offset, encoder_resolution=log.encoder_resolution,
                dac_lsb=log.dac_lsb, dac_bits=log.dac_bits, robot_hash=log.robot_hash,
                source=log.source, description=log.description, extra=dict(log.extra))


def _assert_same(a: RunLog, b: RunLog) -> None:
    assert np.array_equal(a.counts, b.counts) and b.counts.dtype == np.int64
    assert np.array_equal(a.dac_codes, b.dac_codes) and b.dac_codes.dtype == np.int64
    assert np.array_equal(a.q_offset, b.q_offset) and b.q_offset.dtype == np.float64
    for name in ("period", "encoder_resolution", "dac_lsb", "dac_bits", "robot_hash", "source",
                 "description"):
        assert getattr(a, name) == getattr(b, name), name
    assert dict(a.extra) == dict(b.extra)
    assert a == b


# --- construction and derived signals -----------------------------------------------------------

def test_from_signals_takes_the_robot_electronics() -> None:
    log = _log()
    assert log.period == 0.01 and log.encoder_resolution == 2.5e-6
    assert log.dac_lsb == 20.0 / 4096 and log.dac_bits == 12
    assert log.n_samples == N and log.counts.shape == (N, 3) and log.dac_codes.shape == (N, 3)
    assert log.duration == pytest.approx(3.0, rel=1e-12)
    np.testing.assert_allclose(log.times, np.arange(N) * 0.01, rtol=0, atol=1e-15)
    assert log.times[17] == pytest.approx(0.17, abs=1e-15)
    assert not log.counts.flags.writeable and not log.dac_codes.flags.writeable


def test_robot_file_hash_is_sha256_of_the_robot_file_text() -> None:
    h = P.file_hash()
    assert h == hashlib.sha256(P.to_toml_string().encode()).hexdigest()
    assert len(h) == 64
    assert P.replace(gravity=9.79).file_hash() != h


def test_positions_and_voltages_match_the_sensor_model() -> None:
    q, volts = _signals()
    log = _log()
    expected_q = sensors.encoder_reading(P, q, Q_OFFSET)
    np.testing.assert_allclose(log.positions(), expected_q, rtol=0, atol=1e-15)
    assert np.abs(log.positions() - q).max() <= 0.5 * P.encoder_resolution + 1e-15
    expected_v = sensors.dac_output(P, volts)
    np.testing.assert_allclose(log.voltages(), expected_v, rtol=0, atol=1e-15)
    # the saturation of the +-12 V command shows in the log: top code and code 0
    assert log.voltages().max() == pytest.approx(10.0 - 20.0 / 4096, abs=1e-12)
    assert log.voltages().min() == pytest.approx(-10.0, abs=1e-12)
    assert log.dac_codes.max() == 4095 and log.dac_codes.min() == 0
    # zero code is 0 V
    codes = np.full((2, 3), 0x800)
    log0 = RunLog(**{**_kwargs(log), "counts": np.zeros((2, 3), dtype=np.int64),
                     "dac_codes": codes})
    assert np.array_equal(log0.voltages(), np.zeros((2, 3)))
    np.testing.assert_allclose(log0.positions(), Q_OFFSET + 1.25e-6 + np.zeros((2, 3)),
                               rtol=0, atol=1e-15)


def test_equality_and_repr() -> None:
    a, b = _log(), _log()
    assert a == b
    counts = a.counts.copy()
    counts[5, 1] += 1
    assert a != RunLog(**{**_kwargs(a), "counts": counts})
    assert a != RunLog(**{**_kwargs(a), "description": "other"})
    assert "n_samples=300" in repr(a) and "simulation" in repr(a)


# --- files --------------------------------------------------------------------------------------

def test_npz_round_trip_is_exact(tmp_path: Path) -> None:
    log = _log()
    path = tmp_path / "run.npz"
    log.save(path)
    back = RunLog.load(path, expected_period=P.control_period)
    _assert_same(log, back)
    assert back.extra["seed"] == 7 and isinstance(back.extra["seed"], int)
    with np.load(path, allow_pickle=False) as z:
        assert sorted(z.files) == ["counts", "dac_codes", "meta", "q_offset"]
        meta = json.loads(str(z["meta"][()]))
    assert meta["schema"] == RUN_LOG_SCHEMA == "prs3-run-log/1"
    assert meta["period"] == 0.01 and meta["dac_bits"] == 12


def test_csv_round_trip_is_exact(tmp_path: Path) -> None:
    log = _log()
    path = tmp_path / "run.csv"
    log.to_csv(path)
    lines = path.read_text().splitlines()
    assert lines[0] == f'# schema: "{RUN_LOG_SCHEMA}"'
    assert "# period: 0.01" in lines
    header = lines.index(",".join(CSV_COLUMNS))
    assert len(lines) == header + 1 + N
    first = lines[header + 1].split(",")
    assert first[0] == "0" and [int(v) for v in first[1:4]] == log.counts[0].tolist()
    back = RunLog.from_csv(path, expected_period=0.01)
    _assert_same(log, back)


def _csv_lines(tmp_path: Path) -> tuple[list[str], int]:
    path = tmp_path / "run.csv"
    _log().to_csv(path)
    lines = path.read_text().splitlines()
    return lines, lines.index(",".join(CSV_COLUMNS)) + 1


def _write(tmp_path: Path, lines: list[str]) -> Path:
    path = tmp_path / "edited.csv"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_csv_gap_in_k_is_a_missing_sample(tmp_path: Path) -> None:
    lines, first = _csv_lines(tmp_path)
    del lines[first + 17]
    with pytest.raises(RunLogError, match=r"sample k=17 missing \(t = 0\.170 s\)") as err:
        RunLog.from_csv(_write(tmp_path, lines))
    assert err.value.field == "k" and err.value.sample == 17


def test_csv_repeated_sample_raises(tmp_path: Path) -> None:
    lines, first = _csv_lines(tmp_path)
    lines.insert(first + 9, lines[first + 8])
    with pytest.raises(RunLogError, match=r"row 9 .*sample k=8 repeated or out of order"):
        RunLog.from_csv(_write(tmp_path, lines))


@pytest.mark.parametrize(("text", "message"), [
    ("nan", r"row 5, count1 is nan"),
    ("inf", r"row 5, count1 is inf"),
    ("12.5", r"row 5, count1 = '12\.5' is not an integer"),
    ("", r"row 5, count1 is empty"),
])
def test_csv_non_integer_count_raises(tmp_path: Path, text: str, message: str) -> None:
    lines, first = _csv_lines(tmp_path)
    fields = lines[first + 5].split(",")
    fields[2] = text  # count1
    lines[first + 5] = ",".join(fields)
    with pytest.raises(RunLogError, match=message) as err:
        RunLog.from_csv(_write(tmp_path, lines))
    assert err.value.field == "count1" and err.value.sample == 5


def test_csv_bad_header_and_columns(tmp_path: Path) -> None:
    lines, first = _csv_lines(tmp_path)
    bad = [ln for ln in lines if not ln.startswith("# schema")]
    with pytest.raises(RunLogError, match="has no schema"):
        RunLog.from_csv(_write(tmp_path, bad))
    wrong = [ln.replace(RUN_LOG_SCHEMA, "prs3-run-log/9") for ln in lines]
    with pytest.raises(RunLogError, match=r"unknown run-log schema 'prs3-run-log/9'"):
        RunLog.from_csv(_write(tmp_path, wrong))
    cols = lines.copy()
    cols[first - 1] = "k,count0,count1,count2,code0,code1"
    with pytest.raises(RunLogError, match="expected the column header"):
        RunLog.from_csv(_write(tmp_path, cols))
    short = lines.copy()
    short[first + 3] = "3,1,2,3"
    with pytest.raises(RunLogError, match=r"row 3 .* has 4 fields, expected 7"):
        RunLog.from_csv(_write(tmp_path, short))
    no_offset = [ln for ln in lines if not ln.startswith("# q_offset")]
    with pytest.raises(RunLogError, match="has no 'q_offset'"):
        RunLog.from_csv(_write(tmp_path, no_offset))


def test_csv_code_out_of_range_names_sample_and_time(tmp_path: Path) -> None:
    lines, first = _csv_lines(tmp_path)
    fields = lines[first + 42].split(",")
    fields[6] = "4096"  # code2
    lines[first + 42] = ",".join(fields)
    with pytest.raises(RunLogError, match=r"dac_codes\[42, 2\] = 4096 at sample 42 "
                                          r"\(t = 0\.420 s\) is outside \[0, 4095\]"):
        RunLog.from_csv(_write(tmp_path, lines))


def test_wrong_period_raises_on_load_and_check(tmp_path: Path) -> None:
    log = RunLog(**{**_kwargs(_log()), "period": 0.02})
    message = r"log period 0\.02 s differs from the robot's control period 0\.01 s"
    with pytest.raises(RunLogError, match=message):
        log.check_period(P.control_period)
    log.check_period(0.02)  # equal: no error
    log.save(tmp_path / "run.npz")
    log.to_csv(tmp_path / "run.csv")
    with pytest.raises(RunLogError, match=message):
        RunLog.load(tmp_path / "run.npz", expected_period=0.01)
    with pytest.raises(RunLogError, match=message):
        RunLog.from_csv(tmp_path / "run.csv", expected_period=0.01)
    assert RunLog.load(tmp_path / "run.npz").period == 0.02


def test_require_duration() -> None:
    log = _log(50)
    assert log.duration == pytest.approx(0.5)
    with pytest.raises(RunLogError, match=r"log is too short: 0\.50 s < 2\.00 s needed"):
        log.require_duration(2.0)
    log.require_duration(0.5)


def _save_raw(path: Path, **arrays: np.ndarray) -> Path:
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)
    return path


def test_load_rejects_unknown_or_missing_schema_and_missing_arrays(tmp_path: Path) -> None:
    log = _log()
    log.save(tmp_path / "good.npz")
    with np.load(tmp_path / "good.npz", allow_pickle=False) as z:
        arrays = {name: z[name] for name in z.files}
    meta = json.loads(str(arrays["meta"][()]))

    bad = {**arrays, "meta": np.array(json.dumps({**meta, "schema": "prs3-run-log/2"}))}
    with pytest.raises(RunLogError, match=r"unknown run-log schema 'prs3-run-log/2'; this "
                                          r"version reads 'prs3-run-log/1'") as err:
        RunLog.load(_save_raw(tmp_path / "v2.npz", **bad))
    assert err.value.field == "schema"

    no_schema = {k: v for k, v in meta.items() if k != "schema"}
    with pytest.raises(RunLogError, match="has no schema"):
        RunLog.load(_save_raw(tmp_path / "ns.npz", **{**arrays,
                                                      "meta": np.array(json.dumps(no_schema))}))

    for name in ("counts", "dac_codes", "q_offset", "meta"):
        partial = {k: v for k, v in arrays.items() if k != name}
        with pytest.raises(RunLogError, match=f"has no array '{name}'") as err:
            RunLog.load(_save_raw(tmp_path / f"no_{name}.npz", **partial))
        assert err.value.field == name

    no_lsb = {k: v for k, v in meta.items() if k != "dac_lsb"}
    with pytest.raises(RunLogError, match="has no 'dac_lsb'"):
        RunLog.load(_save_raw(tmp_path / "nl.npz", **{**arrays,
                                                      "meta": np.array(json.dumps(no_lsb))}))
    unknown = {**meta, "colour": "red"}
    with pytest.raises(RunLogError, match=r"unknown keys \['colour'\]"):
        RunLog.load(_save_raw(tmp_path / "uk.npz", **{**arrays,
                                                      "meta": np.array(json.dumps(unknown))}))
    float_counts = {**arrays, "counts": arrays["counts"].astype(np.float64)}
    with pytest.raises(RunLogError, match="counts must have an integer dtype, got float64"):
        RunLog.load(_save_raw(tmp_path / "fc.npz", **float_counts))

    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(RunLogError, match=r"junk.npz is not an .npz archive \(it starts with "
                                          r"b'not a ', not a zip file's") as err:
        RunLog.load(tmp_path / "junk.npz")       # numpy itself calls it "pickled data"
    assert "pickle" not in str(err.value) and err.value.field == "file"
    with pytest.raises(RunLogError, match="cannot read run log"):
        RunLog.load(tmp_path / "absent.npz")


# --- validation ---------------------------------------------------------------------------------

def test_codes_out_of_range_name_field_sample_and_time() -> None:
    kw = _kwargs(_log())
    codes = kw["dac_codes"].copy()
    codes[17, 1] = -1
    with pytest.raises(RunLogError, match=r"dac_codes\[17, 1\] = -1 at sample 17 "
                                          r"\(t = 0\.170 s\) is outside \[0, 4095\] of a "
                                          r"12-bit DAC") as err:
        RunLog(**{**kw, "dac_codes": codes})
    assert err.value.field == "dac_codes" and err.value.sample == 17
    codes[17, 1] = 4096
    with pytest.raises(RunLogError, match=r"= 4096 at sample 17"):
        RunLog(**{**kw, "dac_codes": codes})


@pytest.mark.parametrize(("change", "message"), [
    ({"counts": np.zeros((10, 3))}, r"counts must have an integer dtype, got float64"),
    ({"counts": np.zeros((N, 2), dtype=np.int64)}, r"counts must have shape \(N, 3\)"),
    ({"counts": np.zeros((1, 3), dtype=np.int64), "dac_codes": np.zeros((1, 3), dtype=int)},
     r"counts has 1 samples; a run log needs at least 2"),
    ({"dac_codes": np.zeros((N - 1, 3), dtype=np.int64)},
     r"dac_codes has shape \(299, 3\) but counts has \(300, 3\)"),
    ({"dac_codes": np.zeros((N, 3), dtype=bool)}, r"dac_codes must have an integer dtype"),
    ({"period": 0.0}, r"period must be finite and positive, got 0\.0 s"),
    ({"period": math.nan}, r"period must be finite and positive"),
    ({"encoder_resolution": -2.5e-6}, r"encoder_resolution must be finite and positive"),
    ({"dac_lsb": math.inf}, r"dac_lsb must be finite and positive"),
    ({"dac_bits": 12.0}, r"dac_bits must be an integer"),
    ({"q_offset": [0.1, math.nan, 0.1]}, r"q_offset\[1\] is nan"),
    ({"q_offset": [0.1, 0.1]}, r"q_offset must have shape \(3,\)"),
    ({"robot_hash": "abc"}, r"robot_hash must be a SHA-256 hex digest"),
    ({"source": ""}, r"source must be a non-empty string"),
    ({"extra": {"ok": True}}, r"extra\['ok'\] = True: booleans are not allowed"),
    ({"extra": {"x": math.nan}}, r"extra\['x'\] = nan must be a str, an int or a finite float"),
])
def test_invalid_fields_raise_naming_the_field(change: dict, message: str) -> None:
    field = next(iter(change))
    with pytest.raises(RunLogError, match=message) as err:
        RunLog(**{**_kwargs(_log()), **change})
    assert err.value.field == field


def test_extra_is_read_only_and_normalised() -> None:
    log = _log(excitation="multisine", seed=np.int64(3), amp=np.float64(0.5))
    assert dict(log.extra) == {"excitation": "multisine", "seed": 3, "amp": 0.5}
    assert type(log.extra["seed"]) is int
    with pytest.raises(TypeError):
        log.extra["seed"] = 4  # type: ignore[index]


# --- differentiation ----------------------------------------------------------------------------
