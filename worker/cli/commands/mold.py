"""`facecloning mold RESULT_DIR|BUNDLE|MESH --parts 6 --out DIR`: printable injection mold for the skin.

Writes DIR/skin.stl, one STL per mold part (core, outer_1_front, outer_2 ..., core_piece_1 ... where
the core is split), DIR/mold.png and DIR/mold.json with volumes, the silicone volume to mix (ml), each
part's demoldability and print bounding box, the pour (port, vents), the core's peel table and the
cavity check; prints the parts, the vents, the peel table and where the core was split. Exit 1 when a
part is not watertight, the volume or cavity checks fail or a channel is closed.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "mold",
        help="injection mold (core + outer parts) for the skin, as STL files",
        description="Build a 3D-printable injection mold for the skin tet mesh found in a result folder, "
        "a bundle (folder or zip) or a mesh file.",
    )
    parser.add_argument("source", type=Path, help="result folder, bundle, or skin tet mesh file")
    parser.add_argument("--parts", type=int, default=6, help="number of outer parts (default 6)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--wall-mm", type=float, default=None, help="mold block margin around the skin")
    parser.add_argument("--clearance-mm", type=float, default=None, help="gap around registration pins")
    parser.add_argument(
        "--draft-deg", type=float, default=None, help="draft tolerance of the demolding check"
    )
    parser.add_argument(
        "--pour-up",
        type=float,
        nargs=3,
        default=None,
        metavar=("X", "Y", "Z"),
        help="up as the mold is poured (default: +y made perpendicular to the front axis): "
        "a vent at each high point of the cavity, the port at its lowest",
    )
    parser.add_argument(
        "--elongation-at-break",
        type=float,
        default=None,
        help="the silicone's elongation at break, engineering strain (default 3.0 = 300 %%): "
        "the core's peel table is judged against it",
    )
    parser.add_argument(
        "--min-wall-mm",
        type=float,
        default=None,
        help="the thinnest wall a part may have (default 2): every part is checked",
    )
    parser.add_argument(
        "--refined",
        type=Path,
        default=None,
        metavar="REFINE_DIR",
        help="a `facecloning refine` result of this optimize result: its region is merged "
        "into the skin (a refine folder given as the source holds the coarse skin "
        "itself)",
    )
    parser.add_argument(
        "--scan",
        type=Path,
        default=None,
        metavar="BUNDLE|SCAN",
        help="the bundle the skin was designed from (or its neutral face scan, a surface "
        "file): the scan is cast on the face side at its own resolution, the optimized "
        "(and refined) skin's inner side inside",
    )
    parser.add_argument(
        "--face-from-mesh",
        action="store_true",
        help="cast the tet mesh's boundary even where the mesher's shell (the scan on the "
        "face side) lies beside it",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from worker.engine.fabrication import MoldParameters, make_mold

    params = MoldParameters()
    if args.wall_mm is not None:
        params.wall_mm = args.wall_mm
    if args.clearance_mm is not None:
        params.clearance_mm = args.clearance_mm
    if args.draft_deg is not None:
        params.draft_tolerance_deg = args.draft_deg
    if args.elongation_at_break is not None:
        params.elongation_at_break = args.elongation_at_break
    if args.min_wall_mm is not None:
        params.min_wall_mm = args.min_wall_mm
    if args.face_from_mesh:
        params.face_from_scan = False
    if args.pour_up is not None:
        params.pour_up = tuple(args.pour_up)
    summary = make_mold(
        args.source, args.out, parts=args.parts, parameters=params, refined=args.refined, scan=args.scan
    )
    for part in summary["parts"]:
        check = part["demolding"]
        print(
            f"{part['name']:>14}: {part['volume_mm3'] / 1000:8.1f} cm3, {part['pieces']} piece(s), "
            f"pull {_fmt(part['pull_direction'])}, "
            f"demoldable {check['demoldable']} (undercut {check['undercut_area_mm2']:.3f} mm2, "
            f"blocked rays {check['rays_blocked']}/{check['rays_cast']}), " + _walls(part["walls"])
        )
    print(
        f"walls: every part at least {params.min_wall_mm:g} mm thick: {summary['all_walls_ok']}; "
        f"thin only where the skin's own gap is narrower: {summary['walls_thin_only_at_skin_gaps']} "
        f"({summary['walls_thin_where_skin_gap_mm2']:.1f} mm2 there)"
    )
    print(
        f"face side: {summary['face_side']}"
        + (" (the mesher's shell: the scan at its resolution)" if summary["face_side"] == "scan" else "")
    )
    if summary["scan_face"] is not None:
        face = summary["scan_face"]
        print(
            f"  the scan of {face['source']} ({face['scan_vertices']} vertices) on the face side; the "
            f"inner side within {face['inner_side_max_distance_mm']:.1e} mm of the skin's"
        )
    if summary["refined_region"] is not None:
        region = summary["refined_region"]
        print(
            f"refined region ({region['source']}) merged: {region['vertices_moved']} inner vertices moved, "
            f"up to {region['max_offset_mm']:.2f} mm (mean {region['mean_offset_mm']:.2f}), volume "
            f"{region['volume_change_mm3'] / 1000:+.2f} ml"
        )
    print(
        f"poured with up {_fmt(summary['pour']['up'])}: port at {_fmt(summary['injection_port_mm'])} mm "
        f"(opening {summary['injection_port_opening_mm2']:.1f} mm2), {len(summary['vents'])} vents; every "
        f"channel open from the cavity to the outside: {summary['air_channels_open']}"
    )
    for vent in summary["vents"]:
        print(
            f"  vent at {_fmt(vent['point_mm'])} mm ({vent['surface']}), air pocket "
            f"{vent['prominence_mm']:.2f} mm deep, opening {vent['opening_mm2']:.2f} mm2, "
            f"towards {_fmt(vent['direction'])}"
            + (
                ""
                if vent["into_cavity_after_mm"] is None
                else f", into the cavity above after {vent['into_cavity_after_mm']:.2f} mm (a sprue to trim)"
            )
        )
    _print_peel(summary["peel"])
    print(
        f"silicone {summary['silicone_volume_ml']:.1f} ml "
        f"(skin {summary['skin_volume_mm3'] / 1000:.1f} ml); "
        f"reassembly error {summary['reassembly_relative_error']:.1e}; wrote {args.out}/mold.json"
    )
    cavity = summary["cavity_check"]
    print(
        f"cavity check: parts leave the cavity to {cavity['symmetric_difference_mm3']:.2e} mm3, overlap "
        f"{cavity['parts_overlap_mm3']:.2e} mm3, cast {cavity['cast_volume_mm3'] / 1000:.3f} ml "
        f"({cavity['cast_vs_skin_relative_error']:.1e} from the skin): "
        f"{'ok' if cavity['ok'] else 'FAILED'}"
    )
    ok = (
        summary["all_parts_watertight"]
        and summary["reassembly_ok"]
        and summary["silicone_ok"]
        and cavity["ok"]
        and summary["air_channels_open"]
    )
    return 0 if ok else 1


def _walls(walls: dict) -> str:
    if walls["min_wall_mm"] is None:
        return f"no wall under {walls['measured_to_mm']:g} mm"
    text = f"thinnest wall {walls['min_wall_mm']:.2f} mm"
    if not walls["ok"]:
        text += (
            f" ({walls['thin_area_mm2']:.1f} mm2 under {walls['required_mm']:g} mm, "
            f"{walls.get('thin_where_skin_gap_mm2', 0.0):.1f} of it at skin gaps, thinnest at "
            f"{_fmt(walls['thinnest_at_mm'])})"
        )
    return text


_PEEL_ROWS = 10  # the regions of highest strain printed; mold.json lists them all


def _print_peel(peel: dict) -> None:
    print(
        f"peeling the skin off the core (pull {_fmt(peel['pull_direction'])}): {len(peel['regions'])} "
        f"undercut regions, {peel['undercut_area_mm2']:.0f} mm2; "
        f"allowed strain {peel['allowed_strain']:.2f} "
        f"(elongation at break {peel['elongation_at_break']:.2f} / {peel['safety_factor']:.1f})"
    )
    print(f"  {'area mm2':>9} {'depth mm':>9} {'strain':>7} {'lip':>6}  {'peels':>5}  centroid mm")
    for region in peel["regions"][:_PEEL_ROWS]:
        print(
            f"  {region['area_mm2']:9.1f} {region['depth_mm']:9.2f} {region['strain']:7.2f} "
            f"{'closed' if region['closed_lip'] else 'open':>6}  {str(region['peels']):>5}  "
            f"{_fmt(region['centroid_mm'])}"
        )
    if len(peel["regions"]) > _PEEL_ROWS:
        print(f"  ({len(peel['regions']) - _PEEL_ROWS} more, of lower strain, in mold.json)")
    for split in peel["splits"]:
        where = _fmt(split["region"]["centroid_mm"])
        strain = f"strain {split['strain']:.2f} > {split['allowed_strain']:.2f}"
        if split["split"]:
            print(
                f"  core split at {where} mm ({strain}): {', '.join(split['pieces'])} pulled "
                f"{_fmt(split['pull_direction'])}, removed last"
            )
        else:
            print(f"  NOT split at {where} mm ({strain}): {split['reason']}")
    print(
        "  the skin peels off the core" + (" and its pieces" if peel["core_split"] else "")
        if peel["skin_peels_off"]
        else "  NOT every region of the core peels (see above)"
    )


def _fmt(vector: list[float]) -> str:
    return "(" + ", ".join(f"{x:+.2f}" for x in vector) + ")"
