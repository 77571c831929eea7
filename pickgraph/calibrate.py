"""``pickgraph calibrate``: a cell file whose type palette and table colour are measured in one RGB-D
picture of known cubes (``pickgraph.plugins.perception.calibrate.learn_palette``).

The colours are measured under the picture's light; the other fields are those of ``--cell``
(default: today's world). Perception white-balances later pictures against the table colour
written here; services and plugins read the file with ``pickgraph.proto.cell.load_cell``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "learn a cell's type palette from one RGB-D picture of known cubes; write a cell file"
DESCRIPTION = """\
Learn a cell's cube colours (its type palette) and table colour from one RGB-D picture of
known cubes, and write a cell file. Lay out at least one cube of every type where the
camera sees it (not stacked), write down where they are as a scene graph (types 0..n-1:
positions, and yaws if turned), take one picture, and run this command. The cell file keeps
the other fields of --cell; give it to serve --cell, and to the plugins.

Main options: --colour, --depth, --camera (the picture), --cubes (the known cubes),
--names (the types' names, type 0 first), --cell (the cell to start from), --out.

example:
  pickgraph calibrate --colour c.png --depth d.png --camera camera.json --cubes known.json \\
      --names red,green,blue --out cell.json
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--colour", type=Path, required=True, help="colour image (PNG, JPEG, ...)")
    parser.add_argument("--depth", type=Path, required=True, help="depth image (16-bit PNG, mm) or NPY")
    parser.add_argument("--camera", type=Path, required=True, help="camera JSON (intrinsics and pose)")
    parser.add_argument("--cubes", type=Path, required=True, help="scene graph JSON of the known cubes")
    parser.add_argument(
        "--cell", type=Path, default=None, help="cell file to start from (default: today's world)"
    )
    parser.add_argument("--names", default=None, help="comma-separated type names, type 0 first")
    parser.add_argument("--out", type=Path, required=True, help="cell file to write (.json)")


def run(args: argparse.Namespace) -> int:
    from pickgraph.clients.inputs import InputError, load_frame, load_scene
    from pickgraph.cmdline.flags import FlagError, writable
    from pickgraph.plugins.perception.calibrate import learn_palette
    from pickgraph.proto.cell import CellDescription, CellError, load_cell, save_cell

    try:
        writable(args.out, "--out")
        base = load_cell(args.cell) if args.cell else CellDescription.default()
        frame = load_frame(args.colour, args.depth, args.camera)
        cubes = load_scene(args.cubes, "--cubes")
        names = [n.strip() for n in args.names.split(",")] if args.names else None
        cell = learn_palette(frame, cubes, base, names)
        save_cell(cell, args.out)
    except (InputError, CellError, FlagError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for colour in cell.palette:
        print(f"{colour.name:>10}: rgb {colour.rgb}, hue {colour.hue_deg:.0f} deg")
    print(f"table rgb {cell.table_rgb}; wrote {args.out}")
    return 0
