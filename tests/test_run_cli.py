"""`ppme run` and `ppme compile` as a user calls them."""

from __future__ import annotations

import re

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ppme_analysis.cli import compile as compile_cli
from ppme_analysis.cli import run as run_cli

ROOT = Path(__file__).resolve().parent.parent

SMALL_GS = (ROOT / "examples" / "gray_scott.ppme").read_text(encoding="utf-8").replace(
    "grid(256, 256)", "grid(32, 32)").replace("every 100 steps", "every 10 steps")


@pytest.fixture()
def small_gs(tmp_path):
    p = tmp_path / "gs.ppme"
    p.write_text(SMALL_GS, encoding="utf-8")
    return p


def test_run_writes_vtk_csv_and_png(small_gs, tmp_path, capsys):
    out = tmp_path / "out"
    rc = run_cli.main([str(small_gs), "--steps", "20", "--out", str(out), "--no-progress"])
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    assert {"gs.pvd", "gs_000000.vtu", "gs_000010.vtu", "gs_000020.vtu", "gs_mean.csv",
            "gray_scott.png"} <= names
    assert not [n for n in names if n.endswith(".tmp")]  # atomic writes leave no temp file
    import vtk

    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(out / "gs_000020.vtu"))
    r.Update()
    grid = r.GetOutput()
    assert grid.GetNumberOfPoints() == 32 * 32
    assert grid.GetPointData().GetArray("U") is not None
    rows = (out / "gs_mean.csv").read_text().splitlines()
    assert rows[0].split(",")[:4] == ["step", "time", "mean_U", "mean_V"]
    assert [int(r.split(",")[0]) for r in rows[1:]] == [0, 10, 20]
    assert (out / "gray_scott.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    err = capsys.readouterr().err
    assert "1024 particles" in err and "steps/s" in err
    # step 1 (numba compiling or loading the kernels) is timed apart from the rate
    m = re.search(r"20 steps in ([\d.]+) s \(step 1, which compiles or loads the kernels: "
                  r"([\d.]+) s; steps 2-20: ([\d.]+) steps/s, ([\d.e+]+) particle-steps/s\)", err)
    assert m, err
    total, first, per_s, rate = map(float, m.groups())
    assert first <= total
    assert rate == pytest.approx(1024 * per_s, rel=0.01)
    if total - first > 0.2:  # the later steps' rate is theirs alone (printed to 4 digits)
        assert per_s == pytest.approx(19 / (total - first), rel=0.1)


def test_param_override_is_unit_checked(small_gs, tmp_path, capsys):
    out = tmp_path / "o"
    assert run_cli.main([str(small_gs), "--steps", "1", "--param", "dt=2m", "--out", str(out)]) == 2
    assert "[m], but dt is [s]" in capsys.readouterr().err
    assert run_cli.main([str(small_gs), "--steps", "1", "--param", "nope=1", "--out", str(out)]) == 2
    assert "no param 'nope'" in capsys.readouterr().err
    # 500 ms is 0.5 s: the run takes it in SI
    assert run_cli.main([str(small_gs), "--steps", "10", "--param", "dt=500ms", "--out", str(out),
                         "--no-progress", "--no-png"]) == 0
    assert "steps of dt = 0.5" in capsys.readouterr().err
    rows = (out / "gs_mean.csv").read_text().splitlines()
    assert float(rows[-1].split(",")[1]) == pytest.approx(5.0)  # ten steps of 0.5 s


def test_non_finite_value_stops_the_run_naming_step_particle_property(small_gs, tmp_path, capsys):
    # far above the diffusion limit of this 32 x 32 grid (h = 0.078 m: limit about 106 s)
    rc = run_cli.main([str(small_gs), "--steps", "400", "--param", "dt=5000s", "--out",
                       str(tmp_path / "o"), "--no-progress", "--no-png"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "step" in err and "particle" in err and ("U" in err or "V" in err)


def test_program_with_errors_is_not_run(tmp_path, capsys):
    p = tmp_path / "bad.ppme"
    p.write_text(SMALL_GS.replace("Du ∇²U", "Dx ∇²U"), encoding="utf-8")
    assert run_cli.main([str(p), "--steps", "1", "--out", str(tmp_path / "o")]) == 1
    assert "N001" in capsys.readouterr().err


def test_compile_writes_a_module_that_runs_standalone(small_gs, tmp_path):
    out = tmp_path / "gs_module.py"
    assert compile_cli.main([str(small_gs), "-o", str(out)]) == 0
    text = out.read_text()
    assert "@njit(cache=True" in text and "class Simulation(drv.SimulationBase)" in text
    assert "# 26: ∂U/∂t = Du ∇²U - rate U V² + F (1 - U)" in text  # source lines as comments
    r = subprocess.run([sys.executable, str(out), "--steps", "5", "--out", str(tmp_path / "run")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "run" / "gs_mean.csv").exists()


def test_generated_gray_scott_agrees_with_plain_numpy(small_gs, tmp_path):
    """The whole example scene (with its random start) against numpy on the same start."""
    from ppme_analysis.cli.build import check_and_generate, load_module

    ctx, source = check_and_generate(str(small_gs))
    sim = load_module(source, "gs_numpy_check").Simulation()
    c = sim.scene.sets["c"]
    U = c.local("U").reshape(32, 32).copy()
    V = c.local("V").reshape(32, 32).copy()
    sim.run(50)
    h = 2.5 / 32
    Du, Dv, F, k = 2e-5, 1e-5, 0.04, 0.06

    def lap(A):
        return (np.roll(A, 1, 0) + np.roll(A, -1, 0) + np.roll(A, 1, 1) + np.roll(A, -1, 1) - 4 * A) / h**2

    def rhs(U, V):
        r = U * V * V
        return Du * lap(U) - r + F * (1 - U), Dv * lap(V) + r - (F + k) * V

    for _ in range(50):
        k1 = rhs(U, V)
        k2 = rhs(U + 0.5 * k1[0], V + 0.5 * k1[1])
        k3 = rhs(U + 0.5 * k2[0], V + 0.5 * k2[1])
        k4 = rhs(U + k3[0], V + k3[1])
        U, V = U + (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]) / 6, V + (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]) / 6
    assert np.abs(c.local("U").reshape(32, 32) - U).max() <= 1e-12
    assert np.abs(c.local("V").reshape(32, 32) - V).max() <= 1e-12
