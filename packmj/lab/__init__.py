"""The lab side: motion-capture files (C3D, TRC, GRF .mot, OpenSim formats), marker labels and maps, lab axes
and the trunk frame from markers, gait events and cycles, the prepared trial and the measured pack (eq. 11).
Imports the model only; knows nothing of the engines."""
