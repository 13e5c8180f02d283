# The camera faults (sim/closed_loop/faults.py) on the bench's random class with the camera on
# (perception with camera consensus); rendering makes a trial several times slower.
#   rlpf-dock campaign sim/campaign/examples/faults-camera.yaml --out faults-camera.jsonl
name: faults-camera
classes:
  - name: camera-loss
    scenario: "bench:random"
    trials: 20
    camera: true
    faults: {camera: {mode: loss, duration: 3.0}}
  - name: camera-black
    scenario: "bench:random"
    trials: 20
    camera: true
    faults: {camera: {mode: black, duration: 3.0}}
  - name: camera-saturated
    scenario: "bench:random"
    trials: 20
    camera: true
    faults: {camera: {mode: saturated, duration: 3.0}}
