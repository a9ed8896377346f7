"""Generate: new motions bred from pieces of library clips (docs/generate.md).

The modules, each importing only those before it:

- transition_index: the indexed search for transition candidates (pure numpy/scipy);
- transitions: distances, transition points, cutting clips, the transition table;
- blend: joining sub-motions into one motion, and the seam screen;
- table: the one owner of a table's build and its caches (per clip, per query block,
  per table), for the engine, the server's background builder and `iec-motion index`;
- engine: the IEC engine (genes, operators, candidates).

This file imports nothing, so that importing one module does not import them all.
"""
