"""limrsf.eval: scoring a stage's outputs against ground truth.

- `map_accuracy`: a colourised map against a synthetic session's truth: trajectory error (ATE), map-to-mesh
  distance (accuracy, completeness, Chamfer) and the true colours at the map's points.
- `blindspot_metrics` (Eq. 11-15, the paper's blind-spot metrics; neighbour counts in `neighbours`),
  `blindspot_truth` (blind-spot flags against a synthetic session's truth), `blindspot_eval` (both from files:
  `limrsf eval blindspots`), `sweeps` (P, r_m and the density threshold; the best setting over seeds),
  `depth_sweep` (the Poisson depth, one mesh per depth), `images` (Eq. 16-18: `limrsf eval images`), `render`
  (a mesh at a camera's exact pose: `limrsf eval render`), `report` (`limrsf eval report`).

`eval` may read every stage's outputs; no stage imports `eval`.
"""
