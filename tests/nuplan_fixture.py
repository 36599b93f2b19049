"""A GeoPackage in nuPlan's map layer schema, for testing the map reader (nuPlan's own maps are not public).

Written from scratch with sqlite3 and shapely: the GeoPackage tables (gpkg_spatial_ref_sys, gpkg_contents,
gpkg_geometry_columns), nuPlan's meta table and layers, geometries as GeoPackage blobs (header, envelope, WKB) stored
in WGS84 longitude/latitude, so that reading the map exercises the reprojection to the projected CRS named in meta.
"""

from __future__ import annotations

import sqlite3
import struct
from pathlib import Path

import numpy as np
import pyproj
import shapely
import shapely.ops

WGS84 = 4326


def _blob(geom, srs_id: int) -> bytes:
    minx, miny, maxx, maxy = geom.bounds
    flags = 0b0000_0011  # little-endian header, envelope [minx, maxx, miny, maxy]
    return b"GP" + bytes([0, flags]) + struct.pack("<i", srs_id) + struct.pack("<4d", minx, maxx, miny, maxy) + \
        shapely.to_wkb(geom)


def write_gpkg(path: Path, projected_epsg: int, layers: dict[str, tuple[tuple[str, ...], list[tuple]]]) -> Path:
    """Write ``layers`` {name: (field names, [(fid, *fields, geometry in projected metres)])} as a GeoPackage."""
    to_wgs84 = pyproj.Transformer.from_crs(projected_epsg, WGS84, always_xy=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)
    con = sqlite3.connect(path)
    con.executescript("""
        CREATE TABLE gpkg_spatial_ref_sys (srs_name TEXT NOT NULL, srs_id INTEGER PRIMARY KEY,
            organization TEXT NOT NULL, organization_coordsys_id INTEGER NOT NULL, definition TEXT NOT NULL,
            description TEXT);
        CREATE TABLE gpkg_contents (table_name TEXT PRIMARY KEY, data_type TEXT NOT NULL, identifier TEXT,
            description TEXT DEFAULT '', last_change DATETIME, min_x DOUBLE, min_y DOUBLE, max_x DOUBLE,
            max_y DOUBLE, srs_id INTEGER);
        CREATE TABLE gpkg_geometry_columns (table_name TEXT NOT NULL, column_name TEXT NOT NULL,
            geometry_type_name TEXT NOT NULL, srs_id INTEGER NOT NULL, z TINYINT NOT NULL, m TINYINT NOT NULL);
        CREATE TABLE meta (fid INTEGER PRIMARY KEY, key TEXT, value TEXT);
    """)
    con.execute("INSERT INTO gpkg_spatial_ref_sys VALUES ('WGS 84', ?, 'EPSG', ?, ?, '')",
                (WGS84, WGS84, pyproj.CRS.from_epsg(WGS84).to_wkt()))
    con.execute("INSERT INTO meta (key, value) VALUES ('projectedCoordSystem', ?)", (f"EPSG:{projected_epsg}",))
    con.execute("INSERT INTO meta (key, value) VALUES ('version', 'fixture')")
    for name, (fields, rows) in layers.items():
        columns = "".join(f', "{f}"' for f in fields)
        con.execute(f'CREATE TABLE "{name}" (fid INTEGER PRIMARY KEY{columns}, geom BLOB)')
        con.execute("INSERT INTO gpkg_contents (table_name, data_type, identifier, srs_id) VALUES (?, 'features', ?, "
                    "?)", (name, name, WGS84))
        con.execute("INSERT INTO gpkg_geometry_columns VALUES (?, 'geom', 'GEOMETRY', ?, 0, 0)", (name, WGS84))
        for fid, *values, geom in rows:
            lonlat = shapely.transform(geom, lambda xy: np.column_stack(to_wgs84.transform(xy[:, 0], xy[:, 1])))
            marks = ", ".join("?" * (len(values) + 2))
            con.execute(f'INSERT INTO "{name}" VALUES ({marks})', (fid, *values, _blob(lonlat, WGS84)))
    con.commit()
    con.close()
    return path


def corridor_map(path: Path, projected_epsg: int, route: np.ndarray, connector_fid: int = 49584,
                 width: float = 3.5) -> dict:
    """A map along ``route`` (P, 2): two lanes side by side, a lane connector, then one lane.

    The route is the right lane (fid 1002) of lane group 100 for its first 45 %, lane connector ``connector_fid``
    for the next 10 %, lane 1003 (group 101) after that; lane 1001 runs ``width`` to the left of 1002. Returns the
    fids and geometries the test expects back.
    """
    line = shapely.LineString(route)
    total = line.length

    def piece(a: float, b: float) -> shapely.LineString:
        return shapely.ops.substring(line, a * total, b * total)

    first, conn, last = piece(0.0, 0.45), piece(0.45, 0.55), piece(0.55, 1.0)
    left = first.offset_curve(width)
    poly = lambda ln: ln.buffer(width / 2, cap_style="flat")  # noqa: E731
    layers = {
        "baseline_paths": (("lane_fid", "lane_connector_fid"), [
            (1, 1001, None, left), (2, 1002, None, first), (3, 1003, None, last), (4, None, connector_fid, conn)]),
        "lanes_polygons": (("lane_group_fid", "lane_index", "speed_limit_mps"), [
            (1001, 100, 0, 11.0, poly(left)), (1002, 100, 1, 11.0, poly(first)),
            (1003, 101, 0, float("nan"), poly(last))]),
        "lane_connectors": (("exit_lane_fid", "entry_lane_fid", "speed_limit_mps", "lane_group_connector_fid",
                             "traffic_light_stop_line_fids"), [(connector_fid, 1002, 1003, 8.0, 300, "", conn)]),
        "gen_lane_connectors_scaled_width_polygons": (("lane_connector_fid",), [(1, connector_fid, poly(conn))]),
        "lane_groups_polygons": ((), [(100, poly(first).union(poly(left))), (101, poly(last))]),
        "lane_group_connectors": (("from_lane_group_fid", "to_lane_group_fid", "intersection_fid"),
                                  [(300, 100, 101, 400, poly(conn))]),
        "intersections": ((), [(400, conn.buffer(6.0))]),
        "crosswalks": ((), [(500, shapely.Point(*np.asarray(last.coords)[0]).buffer(2.0))]),
        "road_segments": ((), [(600, poly(first).union(poly(left)).buffer(0.05)), (601, poly(last))]),
        "generic_drivable_areas": ((), []),
        "carpark_areas": ((), []),
        "stop_polygons": (("stop_polygon_type_fid",), []),
        "boundaries": ((), []),
    }
    write_gpkg(path, projected_epsg, layers)
    return {"first": first, "connector": conn, "last": last, "left": left}
