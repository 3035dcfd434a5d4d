"""The workflows a user runs: replay and its metrics, the discrepancy analysis, the rig, the virtual lab (synth),
identification, discovery and inspection. Built on the model, the engines and the lab."""
