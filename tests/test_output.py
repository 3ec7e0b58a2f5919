"""The ParaView series: files that VTK (ParaView's reader) and meshio open, pvd index valid."""

import xml.etree.ElementTree as ET

import meshio
import numpy as np
import pytest

from peripoint.output import VtuSeries


@pytest.fixture
def series(tmp_path):
    rng = np.random.default_rng(0)
    pos = rng.random((500, 2))
    s = VtuSeries(tmp_path, "run", pos, np.zeros(500))
    frames = []
    for k in range(3):
        u, v, d = rng.random((500, 2)), rng.random((500, 2)), rng.random(500)
        s.write(k * 1e-6, u, v, d)
        frames.append((u, v, d))
    s.flush()
    return tmp_path, pos, frames


def test_meshio_reads_back_every_field(series):
    out, pos, frames = series
    m = meshio.read(out / "run_0002.vtu")
    u, v, d = frames[2]
    assert np.array_equal(m.points[:, :2], pos)
    assert np.array_equal(m.point_data["displacement"][:, :2], u)
    # Velocity and damage are Float32 in the file (output.VtuSeries).
    assert np.array_equal(m.point_data["velocity"][:, :2], v.astype(np.float32))
    assert np.array_equal(m.point_data["damage"], d.astype(np.float32))
    assert m.cells[0].type == "vertex" and len(m.cells[0].data) == 500


def test_a_3d_series_keeps_every_component(tmp_path):
    rng = np.random.default_rng(2)
    pos, u, v = rng.random((50, 3)), rng.random((50, 3)), rng.random((50, 3))
    VtuSeries(tmp_path, "box", pos, np.zeros(50)).write(0.0, u, v, rng.random(50))
    m = meshio.read(tmp_path / "box_0000.vtu")
    assert np.array_equal(m.points, pos) and np.array_equal(m.point_data["displacement"], u)
    assert np.array_equal(m.point_data["velocity"], v.astype(np.float32))


def test_a_velocity_beyond_float32_is_written_as_it_is(tmp_path):
    # The last frame of a diverging run: Float64 for that frame's velocity, no overflow to inf.
    import warnings

    pos = np.random.default_rng(1).random((20, 2))
    s = VtuSeries(tmp_path, "run", pos, np.zeros(20))
    v = np.ones((20, 2))
    v[3, 1] = 1e300
    v[4, 0] = -np.inf
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s.write(0.0, np.zeros((20, 2)), v, np.zeros(20))
        s.write(1e-6, np.zeros((20, 2)), np.ones((20, 2)), np.zeros(20))
        # Infinities and NaN alone fit Float32.
        s.write(2e-6, np.zeros((20, 2)), np.where(v > 1e299, np.nan, v), np.zeros(20))
    back = meshio.read(tmp_path / "run_0000.vtu").point_data["velocity"]
    assert back.dtype == np.float64 and np.array_equal(back[:, :2], v)
    assert meshio.read(tmp_path / "run_0001.vtu").point_data["velocity"].dtype == np.float32
    back = meshio.read(tmp_path / "run_0002.vtu").point_data["velocity"]
    assert back.dtype == np.float32 and back[4, 0] == -np.inf and np.isnan(back[3, 1])


def test_vtk_reads_the_files_as_paraview_does(series):
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    out, pos, frames = series
    r = vtk.vtkXMLUnstructuredGridReader()
    r.SetFileName(str(out / "run_0001.vtu"))
    r.Update()
    g = r.GetOutput()
    assert g.GetNumberOfPoints() == 500 and g.GetNumberOfCells() == 500
    assert np.array_equal(vtk_to_numpy(g.GetPointData().GetArray("damage")), frames[1][2].astype(np.float32))
    assert np.array_equal(vtk_to_numpy(g.GetPoints().GetData())[:, :2], pos)


def test_the_pvd_follows_the_frames_within_its_interval_and_flush_completes_it(tmp_path, monkeypatch):
    """The collection is written at the first frame, then again once PVD_EVERY_S has passed;
    `flush` (the end of a run) lists every frame."""
    from peripoint import output

    clock = [0.0]
    monkeypatch.setattr(output._time, "monotonic", lambda: clock[0])
    s = VtuSeries(tmp_path, "run", np.zeros((4, 2)), np.zeros(4))

    def listed():
        return [e.get("file") for e in ET.parse(tmp_path / "run.pvd").getroot().iter("DataSet")]

    for k in range(3):
        s.write(k * 1e-6, np.zeros((4, 2)), np.zeros((4, 2)), np.zeros(4))
    assert listed() == ["run_0000.vtu"]
    clock[0] = output.PVD_EVERY_S
    s.write(3e-6, np.zeros((4, 2)), np.zeros((4, 2)), np.zeros(4))
    assert len(listed()) == 4
    s.write(4e-6, np.zeros((4, 2)), np.zeros((4, 2)), np.zeros(4))
    s.flush()
    assert len(listed()) == 5


def test_pvd_lists_every_frame_with_its_time(series):
    out, _, _ = series
    root = ET.parse(out / "run.pvd").getroot()
    sets = list(root.iter("DataSet"))
    assert [e.get("file") for e in sets] == ["run_0000.vtu", "run_0001.vtu", "run_0002.vtu"]
    assert [float(e.get("timestep")) for e in sets] == [0.0, 1e-6, 2e-6]


def test_frames_in_pieces_read_back_as_the_whole_body(tmp_path):
    """Over MPI ranks each rank writes its nodes' piece of a frame and rank 0 the .pvtu over
    them (`output.Piece`): read back, by our reader and by VTK's, the pieces join into the
    whole body's fields, whatever the ranks' shares."""
    from peripoint.output import Piece, read_frame

    rng = np.random.default_rng(3)
    pos, u, v, damage = rng.random((50, 2)), rng.random((50, 2)), rng.random((50, 2)), rng.random(50)
    spans = [(0, 16), (16, 40), (40, 50)]
    for rank, span in enumerate(spans):
        out = tmp_path if rank == 0 else tmp_path / f"scratch{rank}"  # the others' .pvtu go nowhere
        out.mkdir(exist_ok=True)
        s = VtuSeries(out, "run", pos, np.arange(50) % 2, piece=Piece(rank, 3, span, tmp_path))
        s.write(1e-6, u, v, damage)
    points, fields = read_frame(tmp_path / "run_0000.pvtu")
    assert np.array_equal(points[:, :2], pos) and np.array_equal(fields["displacement"][:, :2], u)
    assert np.array_equal(fields["damage"], damage.astype(np.float32))
    assert np.array_equal(fields["node_kind"], np.arange(50) % 2)
    vtk = pytest.importorskip("vtk")
    from vtk.util.numpy_support import vtk_to_numpy

    r = vtk.vtkXMLPUnstructuredGridReader()
    r.SetFileName(str(tmp_path / "run_0000.pvtu"))
    r.Update()
    g = r.GetOutput()
    assert g.GetNumberOfPoints() == 50 and g.GetNumberOfCells() == 50
    assert np.array_equal(vtk_to_numpy(g.GetPoints().GetData())[:, :2], pos)
    assert np.array_equal(vtk_to_numpy(g.GetPointData().GetArray("velocity"))[:, :2], v.astype(np.float32))


def test_the_pieces_of_a_frame_agree_on_the_velocitys_type(tmp_path):
    """One rank's velocity beyond the Float32 range makes every piece of that frame Float64
    (`Piece.any_rank`): the .pvtu declares one type for all."""
    from peripoint.output import Piece, read_frame

    v = np.zeros((30, 2))
    v[25, 0] = 1e300  # in the last piece only
    wide = any(np.abs(v[a:b]).max() > np.finfo(np.float32).max for a, b in [(0, 10), (10, 20), (20, 30)])
    for rank, span in enumerate([(0, 10), (10, 20), (20, 30)]):
        out = tmp_path if rank == 0 else tmp_path / f"scratch{rank}"
        out.mkdir(exist_ok=True)
        piece = Piece(rank, 3, span, tmp_path, any_rank=lambda _: wide)
        VtuSeries(out, "run", np.zeros((30, 2)), np.zeros(30), piece=piece).write(0.0, v, v, np.zeros(30))
    assert 'Name="velocity" NumberOfComponents="3"' in (tmp_path / "run_0000.pvtu").read_text()
    assert '<PDataArray type="Float64" Name="velocity"' in (tmp_path / "run_0000.pvtu").read_text()
    _, fields = read_frame(tmp_path / "run_0000.pvtu")
    assert fields["velocity"].dtype == np.float64 and fields["velocity"][25, 0] == 1e300


def test_overwriting_a_folder_removes_a_run_over_ranks_files_and_keeps_the_rest(tmp_path):
    """`clear_run_files` (--overwrite) takes the frames over pieces and the checkpoint's
    pieces (and what a rank that died left of one) with the run's other files."""
    from peripoint.output import clear_run_files

    names = [
        "run.pvd",
        "run_0000.pvtu",
        "run_pieces/run_0000_0.vtu",
        "run_pieces/run_0000_1.vtu",
        "checkpoint.npz",
        "checkpoint.step0000000100.rank0of2.npz",
        "checkpoint.step0000000100.rank1of2.npz.tmp",
        "summary.json",
    ]
    for name in [*names, "notes.txt", "run_pieces_of_mine.txt"]:
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text("x")
    clear_run_files(tmp_path)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["notes.txt", "run_pieces_of_mine.txt"]
