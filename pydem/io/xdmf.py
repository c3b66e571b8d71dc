"""XDMF (version 3) beside a run's snapshots, so ParaView opens `run.xdmf` as a time series of points.

Every snapshot is a Polyvertex grid whose geometry and attributes point into the snapshot's H5MD
datasets through a hyperslab (the H5MD value arrays carry a time axis of length 1). In ParaView: open
run.xdmf (Xdmf3 reader), then Filters > Glyph, glyph type Sphere, scale array `radius`, scale factor 2
(the glyph's unit sphere has diameter 1); or the Point Gaussian representation with `radius`.
"""
from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

from .atomic import atomic_write_text

_ATTRS = (("radius", "Scalar", 1, "Float"), ("velocity", "Vector", 3, "Float"),
          ("angular_velocity", "Vector", 3, "Float"), ("mass", "Scalar", 1, "Float"),
          ("id", "Scalar", 1, "Int"), ("material", "Scalar", 1, "Int"))


def _item(file, q, n, comps, ntype, prec):
    dims = f"{n} {comps}" if comps > 1 else f"{n}"
    src = f"1 {n} {comps}" if comps > 1 else f"1 {n}"
    start = "0 0 0" if comps > 1 else "0 0"
    stride = "1 1 1" if comps > 1 else "1 1"
    count = f"1 {n} {comps}" if comps > 1 else f"1 {n}"
    rank = 3 if comps > 1 else 2
    return (f'<DataItem ItemType="HyperSlab" Dimensions="{dims}" Type="HyperSlab">'
            f'<DataItem Dimensions="3 {rank}" Format="XML">{start} {stride} {count}</DataItem>'
            f'<DataItem Dimensions="{src}" NumberType="{ntype}" Precision="{prec}" Format="HDF">'
            f'{file}:/particles/all/{q}/value</DataItem></DataItem>')


def xdmf_text(entries) -> str:
    """entries: dicts with file (relative to the XDMF file), step, time, n, float_bytes (4 or 8)."""
    out = ['<?xml version="1.0" ?>', '<Xdmf Version="3.0">', '<Domain>',
           '<Grid Name="particles" GridType="Collection" CollectionType="Temporal">']
    for e in sorted(entries, key=lambda entry: entry["step"]):
        n, fb, file = int(e["n"]), int(e.get("float_bytes", 8)), e["file"]
        out.append(f'<Grid Name={quoteattr("step_%d" % e["step"])} GridType="Uniform">')
        out.append(f'<Time Value="{float(e["time"])!r}"/>')
        out.append(f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1"/>')
        out.append('<Geometry GeometryType="XYZ">' + _item(file, "position", n, 3, "Float", fb) + '</Geometry>')
        for name, typ, comps, ntype in _ATTRS:
            prec = fb if ntype == "Float" else (8 if name == "id" else 4)
            out.append(f'<Attribute Name="{name}" AttributeType="{typ}" Center="Node">'
                       + _item(file, name, n, comps, ntype, prec) + '</Attribute>')
        out.append('</Grid>')
    out += ['</Grid>', '</Domain>', '</Xdmf>', '']
    return "\n".join(out)


def write_xdmf(path, entries, fsync: bool = True) -> Path:
    path = Path(path)
    atomic_write_text(path, xdmf_text(entries), fsync)
    return path


def entries_from_run(run_dir, up_to_step: int | None = None) -> list[dict]:
    """Rebuild the XDMF entries from the snapshot files already in a run folder (used on restart)."""
    import h5py
    out = []
    for p in sorted(Path(run_dir).glob("snap_*.h5")):
        if ".rank" in p.name:             # a rank's part; its snapshot is the file joining the parts
            continue
        try:
            with h5py.File(p, "r") as f:
                v = f["particles/all/position/value"]
                step = int(f["particles/all/position/step"][-1])
                if up_to_step is not None and step > up_to_step:
                    continue
                out.append(dict(file=p.name, step=step, time=float(f["particles/all/position/time"][-1]),
                                n=int(v.shape[1]), float_bytes=v.dtype.itemsize))
        except (OSError, KeyError):
            continue
    return out
