"""CSV, VTK (read back with vtk's own XML reader), PVD, PNG, atomic writes, non-finite check."""

import os
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from ppme_runtime import (CSVSeries, FrameWriter, NonFiniteError, ParticleSet, PropSpec,
                          atomic_open, check_finite, find_nonfinite, read_csv, write_png, write_vtu)


def test_csv_series_header_rows_and_vectors(tmp_path):
    path = tmp_path / "obs.csv"
    s = CSVSeries(path, ["kinetic", "com"])
    s.append(0, 0.0, {"kinetic": 1.25, "com": np.array([0.1, 0.2, 0.3])})
    s.append(100, 0.5, {"kinetic": 1 / 3, "com": np.array([1.0, 2.0, 3.0])})
    header, rows = read_csv(path)
    assert header == ["step", "time", "kinetic", "com_x", "com_y", "com_z"]
    np.testing.assert_array_equal(rows, [[0, 0.0, 1.25, 0.1, 0.2, 0.3], [100, 0.5, 1 / 3, 1, 2, 3]])
    assert [p.name for p in tmp_path.iterdir()] == ["obs.csv"]  # no temporary left behind


def test_atomic_write_keeps_the_old_file_when_the_writer_fails(tmp_path):
    path = tmp_path / "frame.vtu"
    path.write_text("old complete file")
    with pytest.raises(RuntimeError):
        with atomic_open(path, "w") as f:
            f.write("half of a new fi")
            raise RuntimeError("crash in the middle of a write")
    assert path.read_text() == "old complete file"
    assert os.listdir(tmp_path) == ["frame.vtu"]


def test_vtu_is_readable_by_vtk(tmp_path):
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    rng = np.random.default_rng(0)
    pos = rng.uniform(size=(57, 3))
    vel = rng.normal(size=(57, 3))
    ids = np.arange(100, 157, dtype=np.int64)
    rho = rng.uniform(size=57).astype(np.float32)
    path = tmp_path / "f.vtu"
    write_vtu(path, pos, {"v": vel, "id": ids, "rho": rho})
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(path))
    r.Update()
    out = r.GetOutput()
    assert out.GetNumberOfPoints() == 57 and out.GetNumberOfCells() == 57
    np.testing.assert_array_equal(vtk_to_numpy(out.GetPoints().GetData()), pos)
    pd = out.GetPointData()
    np.testing.assert_array_equal(vtk_to_numpy(pd.GetArray("v")), vel)
    np.testing.assert_array_equal(vtk_to_numpy(pd.GetArray("id")), ids)
    np.testing.assert_array_equal(vtk_to_numpy(pd.GetArray("rho")), rho)
    assert out.GetCellType(0) == vtk.VTK_VERTEX


def test_frames_2d_and_pvd_series(tmp_path):
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    ps = ParticleSet("c", 2, {"U": PropSpec(), "w": PropSpec("vector")}, np.random.default_rng(1).uniform(size=(20, 2)))
    ps.local("U")[:] = np.arange(20.0)
    fw = FrameWriter(tmp_path, "gs")
    fw.write(ps, ["U", "w"], 0, 0.0)
    fw.write(ps, ["U", "w"], 100, 100.0)
    root = ET.parse(tmp_path / "gs.pvd").getroot()
    sets = root.find("Collection").findall("DataSet")
    assert [(d.get("timestep"), d.get("file")) for d in sets] == [("0.0", "gs_000000.vtu"),
                                                                  ("100.0", "gs_000100.vtu")]
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(tmp_path / "gs_000100.vtu"))
    r.Update()
    pts = vtk_to_numpy(r.GetOutput().GetPoints().GetData())
    np.testing.assert_array_equal(pts[:, :2], ps.local("pos"))
    assert np.all(pts[:, 2] == 0)
    np.testing.assert_array_equal(vtk_to_numpy(r.GetOutput().GetPointData().GetArray("U")), np.arange(20.0))
    # a pvd reader resolves the series too
    pr = vtk.vtkPVDReader() if hasattr(vtk, "vtkPVDReader") else None
    if pr is not None:
        pr.SetFileName(str(tmp_path / "gs.pvd"))
        pr.Update()
        assert pr.GetNumberOfTimeSteps() == 2


def test_png_snapshot(tmp_path):
    from ppme_runtime import grid

    pts, h = grid([0, 0], [1, 1], (16, 16))
    ps = ParticleSet("c", 2, {"U": PropSpec()}, pts, grid_shape=(16, 16), grid_spacing=h)
    ps.local("U")[:] = pts[:, 0]
    write_png(tmp_path / "c.png", ps, "U")
    data = (tmp_path / "c.png").read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
    ps3 = ParticleSet("g", 3, {"v": PropSpec("vector")}, np.random.default_rng(0).uniform(size=(50, 3)))
    write_png(tmp_path / "g.png", ps3, "v")
    assert (tmp_path / "g.png").read_bytes()[:4] == b"\x89PNG"


def test_nonfinite_check_names_step_particle_and_property():
    ps = ParticleSet("grains", 3, {"v": PropSpec("vector"), "e": PropSpec()}, np.zeros((10, 3)))
    ps.add(np.zeros((1, 3)))
    ps.n_ghost = 0
    assert find_nonfinite(ps) is None
    check_finite([ps], step=3)
    ps.local("v")[7, 2] = np.inf
    ps.local("e")[2] = np.nan
    with pytest.raises(NonFiniteError) as e:
        check_finite([ps], step=42, time=0.5)
    err = e.value
    assert (err.step, err.particle_id, err.prop, err.component) == (42, 7, "v", 2)
    assert "step 42" in str(err) and "particle id 7" in str(err) and "property v[z]" in str(err)
    # a non-finite value in a ghost or free slot is not the program's state: ignored
    ps.local("v")[7, 2] = 0
    ps.local("e")[2] = 0
    ps["e"][ps.n_local:] = np.nan
    check_finite([ps], step=1)
