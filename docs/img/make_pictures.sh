#!/usr/bin/env bash
# Regenerates the README pictures with hivox's own commands:
#   bash docs/img/make_pictures.sh        (from the repository root)
# Each paper scene at 64^3 and 256^3, and level 3 of the knot's 256^3 octree.
set -euo pipefail
cd "$(dirname "$0")/../.."
export PYTHONPATH="$PWD/src${PYTHONPATH:+:$PYTHONPATH}"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
for scene in spheres knot tree; do
  for r in 64 256; do
    python -m hivox.cli voxelize --scene "$scene" -r "$r" -o "$tmp/$scene$r.npz"
    python -m hivox.cli render "$tmp/$scene$r.npz" -o "docs/img/${scene}_${r}.png" --size 320
  done
done
python -m hivox.cli render "$tmp/knot256.npz" -o docs/img/knot_256_octree3.png --level 3 --size 320
python -m hivox.cli slices "$tmp/knot64.npz" -o docs/img/knot_64_slices.png --count 16 --width 640
