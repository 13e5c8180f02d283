# The docking classes of rlpf-dock bench docking, 600 trials each (3000 in all), on held-out
# seeds (bench docking tunes on seeds 0-99: these are 5000-7999).
#   rlpf-dock campaign sim/campaign/examples/docking.yaml --out docking.jsonl --workers 2
name: docking-classes
classes:
  - {name: random, scenario: "bench:random", trials: 600, first_seed: 1000}
  - {name: row2, scenario: "bench:row2", trials: 600, first_seed: 1000}
  - {name: row3, scenario: "bench:row3", trials: 600, first_seed: 1000}
  - {name: obstacle, scenario: "bench:obstacle", trials: 600, first_seed: 1000}
  - {name: wall, scenario: "bench:wall", trials: 600, first_seed: 1000}
