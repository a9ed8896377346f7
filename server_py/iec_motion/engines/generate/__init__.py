"""Generate: new motions bred from pieces of library clips (docs/generate.md).

The modules, each importing only those before it:

- distance: the windowed point-cloud distance in closed form;
- minima: the exhaustive search for transition candidates (local minima of it);
- search_space, transition_index: the indexed search for the same candidates, in
  query blocks that run anywhere (pure numpy/scipy);
- cutting: cutting clips at accepted transitions, the table of what may follow what;
- transitions: clips onto one reference skeleton, thresholds, the whole table build;
- blend: joining sub-motions into one motion;
- seams: the seam screen (a transition's blend judged by its joint accelerations);
- options: the engine's options and their defaults;
- clip_units: each clip on the reference and its index features, cached per clip;
- segment_rows: the preference model's description of every sub-motion, kept beside
  its table;
- table: the one owner of a table's build and its caches (per clip, per query block,
  the candidates, per table, and the tables in use in memory), for the engine, the
  server's background builder and `iec-motion index`;
- records: what a stored generation's sub-motions are (clip, content, frames), and a
  stored gene mapped onto a table cut otherwise;
- engine: the IEC engine (genes, operators, candidates).

This file imports nothing, so that importing one module does not import them all.
"""
