"""Bad input to `tello-fleet sim`: a one-line error naming the culprit and exit code 2."""

from __future__ import annotations

import pytest

from fleet.cli import main


@pytest.mark.parametrize(
    ("argv", "culprit"),
    [
        (["sim", "nowhere"], "nowhere"),
        (["sim", "butterfly", "--shape", "   "], "shape"),
        (["sim", "butterfly", "--shape", "missing-file.png"], "missing-file.png"),
        (["sim", "passage", "--robots", "0"], "--robots"),
        (["sim", "passage", "--robots", "-3"], "--robots"),
        (["sim", "passage", "--duration", "0"], "--duration"),
        (["sim", "passage", "--duration", "-1.5"], "--duration"),
        (["sim", "passage", "--robots", "100000000"], "--robots must be within 1..10000, got 100000000"),
        (["sim", "butterfly", "--duration", "1e12"], "--robots 50 for --duration 1e+12 s is more than 25,000,000"),
        (["sim", "butterfly", "--robots", "10000", "--duration", "200"], "--robots 10000 for --duration 200 s"),
        (["sim", "passage", "--param", "n_a=1000"], "4001 candidate inputs, more than 400"),
        (["sim", "passage", "--param", "k_zz=3"], "k_zz"),
        (["sim", "passage", "--param", "k_a"], "k_a"),
        (["sim", "passage", "--preset", "nope"], "nope"),
        (["sim", "passage", "--method", "boids"], "boids"),
        (["sim", "passage", "--method", "vasarhelyi", "--param", "bogus=1"], "bogus"),
    ],
)
def test_bad_input_is_one_line_exit_2(argv, culprit, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc_info:
        raise SystemExit(main([*argv, "--out", str(tmp_path / "out")]))
    assert exc_info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert culprit in err
    assert not (tmp_path / "out" / "summary.json").exists()


def test_unreadable_image_is_named(tmp_path, capsys):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"definitely not a png")
    code = main(["sim", "butterfly", "--shape", str(bad), "--out", str(tmp_path / "out")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "broken.png" in err
