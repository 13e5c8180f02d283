# One class per fault (sim/closed_loop/faults.py), on the bench's random class (an EPAL
# 3-6 m ahead, turned up to 20 deg, posts and drums beside it, plant parameters off by up to
# 20 %), 100 trials each. The camera faults: faults-camera.yaml (rendering makes them slow).
#   rlpf-dock campaign sim/campaign/examples/faults.yaml --out faults.jsonl --workers 2
name: faults
classes:
  - name: laser-dropout
    scenario: "bench:random"
    trials: 100
    faults: {laser_dropout: {bursts: 3, min_s: 0.2, max_s: 1.5}}
  - name: dead-sector
    scenario: "bench:random"
    trials: 100
    faults: {dead_sector: {width_deg: 15, centre_min_deg: -30, centre_max_deg: 30}}
  - name: scan-delay
    scenario: "bench:random"
    trials: 100
    faults: {scan_delay: {min_s: 0.05, max_s: 0.3}}
  - name: ghosts
    scenario: "bench:random"
    trials: 100
    faults: {ghosts: {per_scan: 5, probability: 0.5, radius: 0.8}}
  - name: solver-fail
    scenario: "bench:random"
    trials: 100
    faults: {solver: {periods: 5, mode: fail}}
  - name: solver-timeout
    scenario: "bench:random"
    trials: 100
    faults: {solver: {periods: 5, mode: timeout}}
  - name: odometry
    scenario: "bench:random"
    trials: 100
    faults: {odometry: {slip: 0.3, slip_s: 1.0, jump_m: 0.05, jump_deg: 1.0}}
  - name: pallet-push
    scenario: "bench:random"
    trials: 100
    faults: {pallet_push: {min_m: 0.05, max_m: 0.2, max_yaw_deg: 3.0}}
  - name: second-pallet
    scenario: "bench:random"
    trials: 100
    faults: {second_pallet: {enabled: true, gap_min: 0.3, gap_max: 0.6}}
