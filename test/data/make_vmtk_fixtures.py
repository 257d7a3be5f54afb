"""Write the VTP/CSV fixtures of test_vmtk_import.py with VTK itself (``pip install vtk``; not a dependency of
the package), the way VMTK writes its files: ``vtkXMLPolyDataWriter`` with its defaults (appended data,
base64-encoded, zlib-compressed; UInt32 headers in VTK 9.7), plus UInt64-header (with 512-byte compression
blocks), raw appended and inline uncompressed variants. Written with VTK 9.7.2.

The geometry is a small synthetic centreline network in millimetres, as VMTK's ``vmtkcenterlines`` gives it:
one line from the inlet to each outlet, all three overlapping along the shared trunk (with 10 um of
independent noise each, as backtraced lines do), radius array ``MaximumInscribedSphereRadius``. Run from the
repository root: ``python test/data/make_vmtk_fixtures.py``.
"""
from pathlib import Path

import numpy as np
import vtk
from vtk.util.numpy_support import numpy_to_vtk

HERE = Path(__file__).resolve().parent


def _arc(p0, p1, bulge, n):
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) * p0 + t * p1 + np.sin(np.pi * t) * bulge


def network():
    """Three inlet-to-outlet lines (mm) and their radii (mm)."""
    rng = np.random.default_rng(7)
    trunk = _arc(np.array([0.0, 0, 0]), np.array([30.0, 0, 0]), np.zeros(3), 61)
    r_trunk = np.linspace(3.0, 2.6, 61)
    a = _arc(trunk[-1], np.array([50.0, 10, 0]), np.array([0, 3.0, 0]), 45)[1:]
    b = _arc(trunk[-1], np.array([48.0, -12, 2]), np.array([0, -2.0, 0]), 45)[1:]
    c = _arc(trunk[30], np.array([20.0, 0, 14]), np.array([0, 0, 1.0]), 30)[1:]
    lines = [(np.vstack([trunk, a]), np.concatenate([r_trunk, np.linspace(2.4, 2.0, 44)])),
             (np.vstack([trunk, b]), np.concatenate([r_trunk, np.linspace(2.2, 1.7, 44)])),
             (np.vstack([trunk[:31], c]), np.concatenate([r_trunk[:31], np.linspace(1.4, 1.0, 29)]))]
    return [(p + rng.normal(scale=0.01, size=p.shape), r) for p, r in lines]


def polydata(lines):
    pts = np.vstack([p for p, _ in lines])
    rad = np.concatenate([r for _, r in lines])
    poly = vtk.vtkPolyData()
    points = vtk.vtkPoints()
    points.SetData(numpy_to_vtk(pts, deep=True))
    poly.SetPoints(points)
    cells = vtk.vtkCellArray()
    start = 0
    for p, _ in lines:
        cells.InsertNextCell(len(p))
        for i in range(len(p)):
            cells.InsertCellPoint(start + i)
        start += len(p)
    poly.SetLines(cells)
    arr = numpy_to_vtk(rad, deep=True)
    arr.SetName("MaximumInscribedSphereRadius")
    poly.GetPointData().AddArray(arr)
    return poly


def branch_extracted(lines):
    """As ``vmtkbranchextractor`` stores it: the lines cut into tracts with a ``GroupIds`` cell array, the
    shared trunk once per centreline through it (the same group id twice)."""
    (pa, ra), (pb, rb), (pc, rc) = lines
    tracts = [(pa[:31], ra[:31], 0), (pa[30:61], ra[30:61], 1), (pa[60:], ra[60:], 2),
              (pb[:31], rb[:31], 0), (pb[30:61], rb[30:61], 1), (pb[60:], rb[60:], 3),
              (pc[:31], rc[:31], 0), (pc[30:], rc[30:], 4)]
    poly = polydata([(p, r) for p, r, _ in tracts])
    gid = numpy_to_vtk(np.array([g for _, _, g in tracts], dtype=np.int32), deep=True)
    gid.SetName("GroupIds")
    poly.GetCellData().AddArray(gid)
    return poly


def tube_surface():
    """A closed tube surface (mm) from VTK's own tube filter, the kind of mesh vmtksurfacewriter stores."""
    line = vtk.vtkLineSource()
    line.SetPoint1(0, 0, 0)
    line.SetPoint2(30, 0, 0)
    line.SetResolution(30)
    tube = vtk.vtkTubeFilter()
    tube.SetInputConnection(line.GetOutputPort())
    tube.SetRadius(2.0)
    tube.SetNumberOfSides(24)
    tube.CappingOn()
    tri = vtk.vtkTriangleFilter()
    tri.SetInputConnection(tube.GetOutputPort())
    tri.Update()
    return tri.GetOutput()


def write(poly, name, mode="default"):
    w = vtk.vtkXMLPolyDataWriter()
    w.SetFileName(str(HERE / name))
    w.SetInputData(poly)
    if mode == "raw":
        w.SetDataModeToAppended()
        w.EncodeAppendedDataOff()
    elif mode == "binary-uncompressed":
        w.SetDataModeToBinary()
        w.SetCompressorTypeToNone()
    elif mode == "uint64":
        w.SetHeaderTypeToUInt64()
        w.SetBlockSize(512)                  # many compressed blocks per array, the last one partial
    w.Write()


def main():
    lines = network()
    poly = polydata(lines)
    write(poly, "vmtk_network_mm.vtp")                       # VMTK's default: appended, base64, zlib, UInt64
    write(poly, "vmtk_network_mm_raw.vtp", "raw")
    write(poly, "vmtk_network_mm_binary.vtp", "binary-uncompressed")
    write(poly, "vmtk_network_mm_uint64.vtp", "uint64")
    with open(HERE / "vmtk_network_mm.csv", "w") as fh:     # the same lines concatenated, each from the inlet
        fh.write("x,y,z,radius\n")
        for p, r in lines:
            for q, rr in zip(p, r):
                fh.write(f"{q[0]:.4f},{q[1]:.4f},{q[2]:.4f},{rr:.4f}\n")
    write(branch_extracted(lines), "vmtk_branches_mm.vtp")
    write(tube_surface(), "vmtk_tube_surface_mm.vtp")


if __name__ == "__main__":
    main()
