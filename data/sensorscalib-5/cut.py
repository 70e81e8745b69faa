#!/usr/bin/env python3
"""Cuts the five top_center_lidar frames of PJLab-ADG/SensorsCalibration down to this
folder (see NOTICE.md): frame 0 is kept byte for byte as `original.pcd`; every frame
is written as `clouds/N.pcd` (binary PCD, fields x y z intensity, float32) keeping the
points within 80 m of the sensor and of them the first of each 0.4 m voxel in file order, and its pose as line N of `poses.txt`
(the top 3x4 of the sensor-to-world matrix, row-major; the source's timestamp column
dropped).

    python3 cut.py SOURCE_DATA_DIR   # the repository's lidar2imu/manual_calib/data
"""
import pathlib
import shutil
import struct
import sys

import numpy as np

VOXEL = 0.4
MAX_RANGE = 80.0  # the pipeline's default range filter drops the rest


def lzf_decompress(src: bytes, size: int) -> bytes:
    out = bytearray()
    i = 0
    while i < len(src):
        ctrl = src[i]
        i += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            out += src[i : i + ctrl + 1]
            i += ctrl + 1
        else:  # back reference
            length = ctrl >> 5
            if length == 7:
                length += src[i]
                i += 1
            ref = len(out) - ((ctrl & 0x1F) << 8) - src[i] - 1
            i += 1
            for _ in range(length + 2):
                out.append(out[ref])
                ref += 1
    if len(out) != size:
        raise ValueError(f"LZF gave {len(out)} bytes, expected {size}")
    return bytes(out)


def read_pcd(path: pathlib.Path) -> dict:
    raw = path.read_bytes()
    header = {}
    pos = 0
    while True:
        end = raw.index(b"\n", pos)
        line = raw[pos:end].decode().strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key] = vals
        if key == "DATA":
            break
    assert header["DATA"] == ["binary_compressed"], header["DATA"]
    fields, sizes, types = header["FIELDS"], header["SIZE"], header["TYPE"]
    n = int(header["POINTS"][0])
    comp, size = struct.unpack_from("<II", raw, pos)
    data = lzf_decompress(raw[pos + 8 : pos + 8 + comp], size)
    cols, off = {}, 0
    for f, s, t in zip(fields, sizes, types):
        dt = np.dtype({"F": "f", "U": "u", "I": "i"}[t] + s)
        cols[f] = np.frombuffer(data, dtype=dt, count=n, offset=off)
        off += n * int(s)
    return cols


def write_pcd(path: pathlib.Path, pts: np.ndarray) -> None:
    head = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z intensity\n"
        "SIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\nDATA binary\n"
    )
    path.write_bytes(head.encode() + pts.astype("<f4").tobytes())


def main() -> None:
    src = pathlib.Path(sys.argv[1])
    here = pathlib.Path(__file__).resolve().parent
    frames = sorted((src / "top_center_lidar").glob("*.pcd"))
    assert len(frames) == 5, frames
    shutil.copyfile(frames[0], here / "original.pcd")
    poses = {}
    for line in (src / "top_center_lidar-pose.txt").read_text().splitlines():
        parts = line.split()
        if len(parts) == 13:
            poses[parts[0]] = parts[1:]
    (here / "clouds").mkdir(exist_ok=True)
    lines = []
    for k, f in enumerate(frames):
        c = read_pcd(f)
        xyz = np.stack([c["x"], c["y"], c["z"], c["intensity"]], axis=1)
        xyz = xyz[np.isfinite(xyz).all(axis=1)]
        xyz = xyz[np.linalg.norm(xyz[:, :3], axis=1) <= MAX_RANGE]
        keys = np.floor(xyz[:, :3] / VOXEL).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        write_pcd(here / "clouds" / f"{k}.pcd", xyz[np.sort(first)])
        lines.append(" ".join(poses[f.stem]))
    (here / "poses.txt").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
