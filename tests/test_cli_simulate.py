"""`conefmu simulate` (issue 3, item 8): the CSV of t, a, F, stage, b_n and gauge strains, and
the PNGs of the paper's figures 6-12. The CSV is compared with direct calls of `model` and,
for case 1, with the committed reference trajectory of tests/reference/ (issue 15, item 5),
so a change of the physics fails here too, not only in the library's tests."""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np
import pytest

import model
from conefmu.cli import SUBCOMMANDS, main
from conefmu.cli.simulate import GAUGE_STRAINS

N_TIMES = 41
N_MODES = 10


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("CONEFMU_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "cli-cache"))


def _read(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array(rows[1:], dtype=float)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One default run (case 2, V = 12 m/s) with plots, N = 10 to keep it short."""
    tmp = tmp_path_factory.mktemp("simulate")
    out, plots = tmp / "sim.csv", tmp / "figs"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("CONEFMU_CACHE_DIR", str(tmp / "cache"))
        code = main(["simulate", "--n-modes", str(N_MODES), "--n-times", str(N_TIMES),
                     "--out", str(out), "--plot", str(plots)])
    assert code == 0
    return out, plots


def test_simulate_reproduces_the_reference_csv(tmp_path):
    """Case 1 (N = 20, the library defaults) through the command line on the grid of
    tests/reference/case1.csv: every column to 1e-7 of its largest value, the tolerance of
    tests/test_reference.py (which says why)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent / "reference"))
    import make_reference as ref
    params, dt, steps = ref.CASES["case1"]
    want = ref.load("case1")
    out = tmp_path / "case1.csv"
    argv = ["simulate", "--n-modes", str(ref.N_MODES), "--t-end", repr(steps * dt),
            "--n-times", str(steps + 1), "--out", str(out),
            "--beta-deg", repr(math.degrees(params["beta"]))]
    for key in ("h", "V", "R", "E", "rho_s", "nu", "rho"):
        argv += [f"--{key.replace('_', '-')}", repr(params[key])]
    assert main(argv) == 0
    header, data = _read(out)
    col = {name: data[:, k] for k, name in enumerate(header)}
    np.testing.assert_allclose(col["t [s]"], want["t"], rtol=1e-13, atol=1e-18)
    pairs = {"a [m]": "a", "F [N]": "F", "stage [1]": "stage"}
    pairs.update({f"b{n} [m]": f"b{n}" for n in range(1, ref.N_MODES + 1)})
    for k, g in enumerate(ref.GAUGES, start=1):
        pairs[f"w@x={g:.2f}R [m]"] = f"gauge{k}.w"
        pairs.update({f"eps_{s}@x={g:.2f}R [1]": f"gauge{k}.eps_{s}" for s in ref.STRAINS})
    bad = []
    for mine, theirs in pairs.items():
        scale = np.abs(want[theirs]).max()
        err = np.abs(col[mine] - want[theirs]).max()
        if not err <= 1e-7 * scale:
            bad.append(f"{mine}: {err:.3g} of {scale:.3g}")
    assert bad == []


def test_registered():
    assert "simulate" in SUBCOMMANDS and "modes" in SUBCOMMANDS


def test_csv_columns_and_values(run):
    path, _ = run
    header, data = _read(path)
    gauges = ("0.25", "0.50", "0.75", "0.95")
    expected = ["t [s]", "a [m]", "F [N]", "stage [1]"] + [f"b{n} [m]" for n in
                                                         range(1, N_MODES + 1)]
    for g in gauges:
        expected.append(f"w@x={g}R [m]")
        expected += [f"eps_{name}@x={g}R [1]" for name in GAUGE_STRAINS]
    assert header == expected
    assert data.shape == (N_TIMES, len(expected))
    assert "eps_xx_outer@x=0.50R [1]" in header

    cone = model.Cone.case2(12.0)                          # the defaults
    t = np.linspace(0.0, 3.0 * cone.T_sc, N_TIMES)
    np.testing.assert_allclose(data[:, 0], t, rtol=1e-11)
    ref = model.simulate(cone, N_MODES, t_eval=t)
    col = {name: data[:, k] for k, name in enumerate(header)}
    np.testing.assert_allclose(col["a [m]"], ref.a, rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(col["F [N]"], ref.F, rtol=1e-10, atol=1e-6)
    np.testing.assert_array_equal(col["stage [1]"], ref.stage)
    for n in range(N_MODES):
        np.testing.assert_allclose(col[f"b{n + 1} [m]"], ref.b[:, n], rtol=1e-10,
                                   atol=1e-10 * np.abs(ref.b).max())
    x = np.array([0.25, 0.5, 0.75, 0.95]) * cone.R
    w, s = ref.w(x), ref.strains(x)
    for k, g in enumerate(gauges):
        np.testing.assert_allclose(col[f"w@x={g}R [m]"], w[:, k], rtol=1e-10,
                                   atol=1e-10 * np.abs(w).max())
        for name in GAUGE_STRAINS:
            np.testing.assert_allclose(col[f"eps_{name}@x={g}R [1]"], s[name][:, k],
                                       rtol=1e-10, atol=1e-10 * np.abs(s[name]).max())
    # physical sanity: the cone is wetted at the end, the impact stage ends near pi/4 T_sc
    assert col["a [m]"][-1] == pytest.approx(cone.R)
    assert set(np.unique(col["stage [1]"])) == {1.0, 2.0}
    t_star = t[np.argmax(col["stage [1]"] == 2)]
    assert 0.7 * cone.T_sc < t_star < 0.9 * cone.T_sc


def test_plots_written(run):
    _, plots = run
    names = sorted(p.name for p in plots.glob("*.png"))
    assert names == ["fig06_wetted_radius_and_modes.png", "fig07_08_deflection.png",
                     "fig09_strain_distributions.png", "fig10_strain_histories.png",
                     "fig11_12_pressure.png", "force.png"]
    for name in names:
        data = (plots / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_options_and_summary(tmp_path, capsys):
    """Cone options, --gauges, --t-end, --method; the summary names t* and the CSV."""
    out = tmp_path / "sub" / "c1.csv"
    argv = ["simulate", "--h", "1.5e-3", "--beta-deg", "6", "--V", "8.28", "--R", "0.128",
            "--E", "1.2e11", "--rho-s", "2700", "--n-modes", "6", "--n-times", "11",
            "--t-end", "2e-3", "--gauges", "0.3", "0.625", "--method", "paper-rk4",
            "--da", "1e-3", "--out", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "t* =" in text and str(out) in text
    header, data = _read(out)
    assert data.shape == (11, 4 + 6 + 2 * 5)
    assert "eps_tt_inner@x=0.30R [1]" in header and "w@x=0.625R [m]" in header
    assert data[-1, 0] == pytest.approx(2e-3)
    cone = model.Cone.case1()
    ref = model.simulate(cone, 6, t_eval=np.linspace(0, 2e-3, 11), method="paper-rk4", da=1e-3)
    np.testing.assert_allclose(data[:, 1], ref.a, rtol=1e-10)


@pytest.mark.parametrize("argv, flag", [
    (["--gauges", "1.5"], "--gauges"),
    (["--gauges", "0"], "--gauges"),
    (["--n-times", "1"], "--n-times"),
    (["--t-end", "-1"], "--t-end"),
    (["--rtol", "0.5"], "--rtol"),
    (["--method", "nope"], "--method"),
    (["--n-modes", "0"], "--n-modes"),
    (["--beta-deg", "45"], "--beta-deg"),
])
def test_bad_input_is_a_usage_error(tmp_path, capsys, argv, flag):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--out", str(tmp_path / "x.csv")] + argv)
    assert info.value.code == 2
    assert flag in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_breakdown_exits_1(tmp_path, capsys):
    """The flexible plate of the breakdown test: a clear error, status 1, no CSV."""
    argv = ["simulate", "--model", "plate", "--h", "0.5e-3", "--beta-deg", "6", "--V", "15",
            "--R", "0.128", "--E", "1.2e11", "--rho-s", "2700", "--n-modes", "20",
            "--n-times", "5", "--out", str(tmp_path / "x.csv")]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "Wagner condition" in err and "a/R =" in err
    assert not (tmp_path / "x.csv").exists()


# ------------------------------------------------------------------- entry motion (issue 13)
def test_free_drop_columns_obey_newton(tmp_path):
    """--drop-mass on the rigid cone: the four motion columns come last, and they obey the
    body's own law M acc = M g - F (the rigid cone has no shell momentum) and z = int V dt;
    the speed starts at --V. Cheap checks that need no second run of the model."""
    out = tmp_path / "drop.csv"
    M, g, V0 = 400.0, 9.81, 8.0
    assert main(["simulate", "--model", "rigid", "--V", str(V0), "--drop-mass", str(M),
                 "--z0", "0.02", "--n-modes", "4", "--n-times", "801",
                 "--t-end", "0.03", "--out", str(out)]) == 0
    header, data = _read(out)
    assert header[-4:] == ["V [m/s]", "z [m]", "acc [m/s2]", "m_added [kg]"]
    t, F, V, z, acc = data[:, 0], data[:, 2], data[:, -4], data[:, -3], data[:, -2]
    np.testing.assert_allclose(acc, g - F / M, rtol=1e-9, atol=1e-9 * g)
    assert V[0] == pytest.approx(V0) and z[0] == pytest.approx(-0.02)
    z_trapz = z[0] + np.concatenate([[0.0], np.cumsum(np.diff(t) * (V[1:] + V[:-1]) / 2)])
    np.testing.assert_allclose(z, z_trapz, rtol=0, atol=1e-6)
    assert V[-1] < V0 - 0.5                     # the water did slow it down


def test_speed_csv_is_followed(tmp_path):
    """--speed-csv: the body moves at the speed of the file (a straight line is reproduced
    by the spline exactly) and its depth is the line's integral; the run ends at the last
    sample unless --t-end says otherwise."""
    speeds, out = tmp_path / "v.csv", tmp_path / "run.csv"
    T = 0.012
    with open(speeds, "w") as fh:
        fh.write("t [s],V [m/s]\n")
        for t in np.linspace(0.0, T, 13):
            fh.write(f"{float(t)!r},{6.0 + 100.0 * float(t)!r}\n")
    assert main(["simulate", "--speed-csv", str(speeds), "--n-modes", "6", "--n-times", "25",
                 "--out", str(out)]) == 0
    header, data = _read(out)
    t, V, z = data[:, 0], data[:, -4], data[:, -3]
    assert t[-1] == pytest.approx(T)
    np.testing.assert_allclose(V, 6.0 + 100.0 * t, rtol=1e-10)
    np.testing.assert_allclose(z, 6.0 * t + 50.0 * t**2, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("argv, flag", [
    (["--drop-mass", "1"], "--drop-mass: mass must exceed the shell's own mass"),
    (["--drop-mass", "-5"], "--drop-mass"),
    (["--drop-mass", "2000", "--gravity", "-1"], "--gravity"),
    (["--gravity", "3"], "--gravity goes with --drop-mass"),
    (["--z0", "-0.1"], "--z0"),
    (["--speed-csv", "/nonexistent/v.csv"], "--speed-csv: cannot read"),
    (["--drop-mass", "2000", "--speed-csv", "v.csv"], "not allowed with"),
])
def test_bad_motion_is_a_usage_error(tmp_path, capsys, argv, flag):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--out", str(tmp_path / "x.csv")] + argv)
    assert info.value.code == 2
    assert flag in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_speed_csv_too_short_or_malformed(tmp_path, capsys):
    short, bad = tmp_path / "short.csv", tmp_path / "bad.csv"
    short.write_text("t,V\n0,8\n0.001,8\n")
    bad.write_text("t,V\n0,8\nzero,8\n")
    for argv, text in ((["--speed-csv", str(short), "--t-end", "0.01"],
                        "past the prescribed speed's last sample (t = 0.001 s)"),
                       (["--speed-csv", str(bad)], "line 3: expected two numbers")):
        with pytest.raises(SystemExit) as info:
            main(["simulate", "--out", str(tmp_path / "x.csv")] + argv)
        assert info.value.code == 2
        assert text in capsys.readouterr().err
