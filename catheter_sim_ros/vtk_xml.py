"""VTK XML PolyData (``.vtp``) as VTK and VMTK write it, without VTK.

    poly = read_polydata("centerlines.vtp", what="centreline")
    poly.points (N, 3), poly.lines / poly.polys (lists of index arrays), poly.point_data / poly.cell_data

Every encoding of the VTK XML format (https://docs.vtk.org/en/latest/design_documents/VTKFileFormats.html):
``ascii``; inline ``binary`` (base64); ``appended`` data, base64-encoded or raw; uncompressed or compressed
with ``vtkZLibDataCompressor`` (VTK's and VMTK's default); ``header_type`` UInt32 or UInt64; little- or
big-endian. Errors name the file, what it was read as, and the problem.
"""
from __future__ import annotations

import base64
import binascii
import math
import xml.etree.ElementTree as ET
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["PolyData", "read_polydata", "parse_polydata"]

_TYPES = {"Float32": "f4", "Float64": "f8", "Int8": "i1", "UInt8": "u1", "Int16": "i2", "UInt16": "u2",
          "Int32": "i4", "UInt32": "u4", "Int64": "i8", "UInt64": "u8"}


@dataclass
class PolyData:
    """The first piece of a VTP file: ``points`` (N, 3), cells as lists of point-index arrays, and the point and
    cell arrays by name (components last)."""

    points: np.ndarray
    lines: list = field(default_factory=list)
    polys: list = field(default_factory=list)
    point_data: dict = field(default_factory=dict)
    cell_data: dict = field(default_factory=dict)


class _Reader:
    def __init__(self, path: Path, what: str, data: bytes):
        self.path, self.what = path, what
        head, self.appended, self.appended_encoding = self._split_appended(data)
        try:
            self.root = ET.fromstring(head)
        except ET.ParseError as exc:
            self.fail(f"malformed XML: {exc}")
        if self.root.tag != "VTKFile":
            self.fail(f"not a VTK XML file (root element {self.root.tag!r})")
        if self.root.get("type") != "PolyData":
            self.fail(f"VTK file of type {self.root.get('type')!r}, expected PolyData")
        order = self.root.get("byte_order", "LittleEndian")
        if order not in ("LittleEndian", "BigEndian"):
            self.fail(f"byte_order {order!r} is not LittleEndian or BigEndian")
        self.endian = "<" if order == "LittleEndian" else ">"
        header = self.root.get("header_type", "UInt32")
        if header not in ("UInt32", "UInt64"):
            self.fail(f"header_type {header!r} is not UInt32 or UInt64")
        self.header = np.dtype(self.endian + _TYPES[header])
        compressor = self.root.get("compressor")
        if compressor not in (None, "", "vtkZLibDataCompressor"):
            self.fail(f"compressor {compressor!r} is not supported (only vtkZLibDataCompressor, VTK's default)")
        self.compressed = bool(compressor)

    def fail(self, problem: str):
        raise ValueError(f"{self.what} {str(self.path)!r}: {problem}")

    def _split_appended(self, data: bytes):
        """The XML without its AppendedData payload (raw appended data is not XML), the payload and its
        encoding."""
        start = data.find(b"<AppendedData")
        if start < 0:
            return data, None, None
        tag_end = data.find(b">", start)
        mark = data.find(b"_", tag_end)
        end = data.rfind(b"</AppendedData>")
        if tag_end < 0 or mark < 0 or end < mark:
            self.fail("malformed AppendedData section")
        tag = data[start:tag_end + 1].decode("ascii", errors="replace")
        encoding = "raw" if 'encoding="raw"' in tag else "base64"
        payload = data[mark + 1:end]
        if encoding == "base64":
            payload = b"".join(payload.split())
        return data[:start] + b"</VTKFile>", payload, encoding

    # -- one DataArray -------------------------------------------------------------------------------------
    def array(self, node) -> np.ndarray:
        name = node.get("Name", "?")
        kind = node.get("type", "")
        if kind not in _TYPES:
            self.fail(f"DataArray {name!r}: type {kind!r} is not supported")
        dtype = np.dtype(self.endian + _TYPES[kind])
        fmt = node.get("format", "ascii")
        try:
            if fmt == "ascii":
                values = np.array((node.text or "").split(), dtype=float).astype(dtype)
            elif fmt == "binary":
                values = np.frombuffer(self._encoded((node.text or "").encode("ascii"), 0), dtype=dtype)
            elif fmt == "appended":
                if self.appended is None:
                    self.fail(f"DataArray {name!r} is appended, but the file has no AppendedData")
                offset = int(node.get("offset", "0"))
                raw = (self._encoded(self.appended, offset) if self.appended_encoding == "base64"
                       else self._raw(self.appended, offset))
                values = np.frombuffer(raw, dtype=dtype)
            else:
                self.fail(f"DataArray {name!r}: format {fmt!r} is not ascii, binary or appended")
        except (ValueError, binascii.Error, zlib.error, IndexError) as exc:
            if str(exc).startswith(f"{self.what} "):
                raise
            self.fail(f"DataArray {name!r}: cannot decode its {fmt} data ({exc})")
        comps = int(node.get("NumberOfComponents", "1"))
        if comps > 1:
            if values.size % comps:
                self.fail(f"DataArray {name!r}: {values.size} values for {comps} components")
            values = values.reshape(-1, comps)
        return values

    def _ints(self, raw: bytes, count: int) -> np.ndarray:
        need = count * self.header.itemsize
        if len(raw) < need:
            raise ValueError("truncated header")
        return np.frombuffer(raw[:need], dtype=self.header).astype(np.int64)

    def _raw(self, buf: bytes, offset: int) -> bytes:
        """Raw appended data at ``offset``: a header, then the (compressed) bytes."""
        size = self.header.itemsize
        if not self.compressed:
            n = int(self._ints(buf[offset:], 1)[0])
            return buf[offset + size:offset + size + n]
        nb = int(self._ints(buf[offset:], 1)[0])
        head = self._ints(buf[offset:], 3 + nb)
        start = offset + (3 + nb) * size
        return self._inflate(head, buf[start:start + int(head[3:].sum())])

    def _encoded(self, text: bytes, offset: int) -> bytes:
        """Base64 data at ``offset``: uncompressed, VTK encodes header and bytes together; compressed, the
        header and the compressed blocks are encoded separately."""
        size = self.header.itemsize
        text = b"".join(text[offset:].split())
        if not self.compressed:
            first = base64.b64decode(text[:4 * math.ceil(size / 3) + 4])
            n = int(self._ints(first, 1)[0])
            raw = base64.b64decode(text[:4 * math.ceil((size + n) / 3)])
            return raw[size:size + n]
        nb = int(self._ints(base64.b64decode(text[:4 * size]), 3)[0])        # 3 ints = 4 * size chars
        head_chars = 4 * math.ceil((3 + nb) * size / 3)
        head = self._ints(base64.b64decode(text[:head_chars]), 3 + nb)
        body = text[head_chars:head_chars + 4 * math.ceil(int(head[3:].sum()) / 3)]
        return self._inflate(head, base64.b64decode(body))

    @staticmethod
    def _inflate(head: np.ndarray, blocks: bytes) -> bytes:
        nb, block, last = (int(x) for x in head[:3])
        out, pos = [], 0
        for k, csize in enumerate(head[3:3 + nb]):
            chunk = zlib.decompress(blocks[pos:pos + int(csize)])
            expected = last if (k == nb - 1 and last) else block
            if len(chunk) != expected:
                raise ValueError(f"block {k} inflates to {len(chunk)} bytes, header says {expected}")
            out.append(chunk)
            pos += int(csize)
        return b"".join(out)

    # -- the piece -----------------------------------------------------------------------------------------
    def cells(self, piece, kind: str, n_points: int) -> list:
        node = piece.find(f"./{kind}")
        if node is None:
            return []
        conn = node.find("./DataArray[@Name='connectivity']")
        offs = node.find("./DataArray[@Name='offsets']")
        if conn is None or offs is None:
            self.fail(f"{kind} without connectivity and offsets arrays")
        c = self.array(conn).astype(np.int64).ravel()
        o = self.array(offs).astype(np.int64).ravel()
        if o.size and (np.any(np.diff(o) < 0) or o[0] < 0 or o[-1] > c.size):
            self.fail(f"{kind} offsets are not increasing within the {c.size} connectivity entries")
        if c.size and (c.min() < 0 or c.max() >= n_points):
            self.fail(f"{kind} refer to points outside 0..{n_points - 1}")
        return [c[a:b] for a, b in zip(np.concatenate(([0], o[:-1])), o)]

    def polydata(self) -> PolyData:
        piece = self.root.find("./PolyData/Piece")
        if piece is None:
            self.fail("no PolyData/Piece element")
        pts = piece.find("./Points/DataArray")
        if pts is None:
            self.fail("no Points")
        points = self.array(pts).astype(float).reshape(-1, 3)
        out = PolyData(points, self.cells(piece, "Lines", points.shape[0]), self.cells(piece, "Polys", points.shape[0]))
        for section, target in (("PointData", out.point_data), ("CellData", out.cell_data)):
            for node in piece.findall(f"./{section}/DataArray"):
                if node.get("Name"):
                    target[node.get("Name")] = self.array(node)
        return out


def read_polydata(path, what: str = "VTP file") -> PolyData:
    """The first piece of the VTP file at ``path``; ``what`` names it in errors (``mesh``, ``centreline``)."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ValueError(f"{what} {str(p)!r}: cannot read ({exc.strerror or exc})") from None
    return parse_polydata(data, p, what)


def parse_polydata(data: bytes, path, what: str = "VTP file") -> PolyData:
    """The first piece of a VTP file's contents ``data``, read from ``path`` (named in errors, with ``what``)."""
    return _Reader(Path(path), what, data).polydata()
