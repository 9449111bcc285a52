"""The `conefmu` command line: `conefmu modes` (issue 2)."""

from __future__ import annotations

import re

import pytest

from conefmu.cli import SUBCOMMANDS, main


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CONEFMU_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cli-cache"))


def _rows(text: str):
    """(n, dry, wet, ratio) of each line of the frequency table."""
    return [tuple(float(v) for v in m.groups()) for m in re.finditer(
        r"^\s+(\d+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s*$", text, re.MULTILINE)]


def test_modes_default_is_case2(capsys):
    """Defaults are case 2: dry 247.24 / 336.18 / 479.00 Hz (paper 247.25 / 336.2 / 479),
    T_im / T_1^(w) = 1.131 (paper 1.13), dynamic regime."""
    assert main(["modes"]) == 0
    out = capsys.readouterr().out
    rows = _rows(out)
    assert [r[0] for r in rows] == [1, 2, 3, 4]
    assert [r[1] for r in rows[:3]] == pytest.approx([247.25, 336.2, 479.0], rel=1e-3)
    for _, dry, wet, ratio in rows:
        assert ratio == pytest.approx(wet / dry, abs=1e-4)
        assert wet < dry
    assert re.search(r"T_im / T_1\^\(w\) = 1\.13", out)
    assert re.search(r"^regime: dynamic", out, re.MULTILINE)


def test_modes_options(capsys):
    """--beta-deg is in degrees; --V 6 is the quasi-static case (paper 2.26); --count."""
    assert main(["modes", "--beta-deg", "5", "--count", "2", "--n-modes", "24"]) == 0
    rows = _rows(capsys.readouterr().out)
    assert len(rows) == 2 and rows[0][1] == pytest.approx(141.5, rel=1e-3)
    assert main(["modes", "--V", "6"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"T_im / T_1\^\(w\) = 2\.26", out)
    assert re.search(r"^regime: quasi-static", out, re.MULTILINE)


def test_modes_case1_parameters(capsys):
    argv = ["modes", "--h", "1.5e-3", "--beta-deg", "6", "--V", "8.28", "--R", "0.128",
            "--E", "1.2e11", "--rho-s", "2700", "--nu", "0.3", "--rho", "1000"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert re.search(r"T_im / T_1\^\(w\) = 0\.558", out)
    assert re.search(r"^regime: impulsive", out, re.MULTILINE)


@pytest.mark.parametrize("argv, flag", [
    (["modes", "--beta-deg", "40"], "--beta-deg"),
    (["modes", "--beta-deg", "0"], "--beta-deg"),
    (["modes", "--h", "-1"], "--h"),
    (["modes", "--nu", "0.6"], "--nu"),
    (["modes", "--count", "30"], "--count"),
    (["modes", "--n-modes", "0"], "--n-modes"),
])
def test_modes_bad_input_is_a_usage_error(capsys, argv, flag):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    assert flag in capsys.readouterr().err


def test_plot_writes_png(tmp_path, capsys):
    path = tmp_path / "fig5.png"
    assert main(["modes", "--plot", str(path)]) == 0
    assert str(path) in capsys.readouterr().out
    data = path.read_bytes()
    assert len(data) > 10_000 and data[:8] == b"\x89PNG\r\n\x1a\n"


def test_subcommand_registry_and_help(capsys):
    assert "modes" in SUBCOMMANDS
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    assert "modes" in capsys.readouterr().out
    with pytest.raises(SystemExit) as info:
        main([])                                     # a subcommand is required
    assert info.value.code == 2
