# A 460 m single-level procedural mine with one loop: four junctions, three dead ends,
# no stope and no collapse (the default mission's world).
kind: mine
name: loop-mine
seed: 13
target_length_m: 400
drift_spacing_m: 30
loops: 1
dead_end_headings: 1
stopes: 0
collapses: 0
rubble_per_100m: 1
