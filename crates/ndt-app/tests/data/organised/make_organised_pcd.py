"""Makes organised.pcd: an organised (WIDTH x HEIGHT) lidar scan in the layout PCL / ROS drivers
write, with NaN points where a beam has no return, and organised_expected.json with the counts
the test checks (computed here, independently of the Rust reader).

The scan: 32 rings (HEIGHT) x 128 azimuths (WIDTH) from a sensor at the origin, elevations -15 to
+15 degrees, inside a 16 m x 12 m room whose walls are 3 m high (floor at z = -1.7). A beam that
leaves the room over the walls has no return: its point is NaN, so the upper rings are whole NaN
rows. A few more beams (seeded) are NaN dropouts. Fields x y z intensity, F4, DATA binary.
PCL's in-memory `is_dense` is false for such a cloud; the file does not store it (`HEIGHT > 1`
says organised).

Run: python3 make_organised_pcd.py   (numpy only; writes beside this script)
"""

import json
import pathlib

import numpy as np

WIDTH, HEIGHT = 128, 32
HALF_X, HALF_Y, FLOOR_Z, CEIL_Z = 8.0, 6.0, -1.7, 1.3


def scan():
    el = np.radians(np.linspace(-15.0, 15.0, HEIGHT))[:, None]  # row = ring
    az = np.radians(np.arange(WIDTH) * 360.0 / WIDTH)[None, :]
    d = np.stack(
        np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)),
        axis=-1,
    )  # [HEIGHT, WIDTH, 3], unit rays
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(np.abs(d[..., 0]) > 1e-12, HALF_X / np.abs(d[..., 0]), np.inf)
        ty = np.where(np.abs(d[..., 1]) > 1e-12, HALF_Y / np.abs(d[..., 1]), np.inf)
        tf = np.where(d[..., 2] < -1e-12, FLOOR_Z / d[..., 2], np.inf)
    t_wall = np.minimum(tx, ty)
    hit_wall_z = t_wall * d[..., 2]
    wall_ok = (hit_wall_z >= FLOOR_Z) & (hit_wall_z <= CEIL_Z)
    t = np.where(tf < t_wall, tf, np.where(wall_ok, t_wall, np.nan))
    xyz = (d * t[..., None]).astype(np.float32)
    rng = np.random.default_rng(15)
    dropout = rng.random((HEIGHT, WIDTH)) < 0.02
    xyz[dropout] = np.nan
    return xyz.reshape(-1, 3)


def main():
    here = pathlib.Path(__file__).resolve().parent
    xyz = scan()
    n = xyz.shape[0]
    intensity = np.linspace(0.0, 1.0, n, dtype=np.float32)
    records = np.empty((n, 4), dtype="<f4")
    records[:, :3] = xyz
    records[:, 3] = intensity
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {WIDTH}\nHEIGHT {HEIGHT}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    (here / "organised.pcd").write_bytes(header.encode("ascii") + records.tobytes())
    bad = ~np.isfinite(xyz).all(axis=1)
    rows_all_nan = int(bad.reshape(HEIGHT, WIDTH).all(axis=1).sum())
    good = xyz[~bad].astype(np.float64)
    expected = {
        "points": int(n),
        "non_finite": int(bad.sum()),
        "first_non_finite": int(np.argmax(bad)),
        "finite": int((~bad).sum()),
        "rows_all_nan": rows_all_nan,
        "beyond_7m": int((np.linalg.norm(good, axis=1) > 7.0).sum()),
    }
    (here / "organised_expected.json").write_text(json.dumps(expected, indent=1) + "\n")
    print(expected)


if __name__ == "__main__":
    main()
