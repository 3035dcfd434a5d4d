"""The model: the pack and its suspension, the effects, the trunk motion, the walking generator, the frames and
the simulated response. Imports nothing above itself (only ``packmj.errors``, ``files``, ``progress``)."""
