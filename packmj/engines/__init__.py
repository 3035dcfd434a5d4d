"""The engines that move the pack along the trunk: MuJoCo (the reference, with the compiled drive), the analytic
RK4 engine, the batched C kernel (``chain``), the periodic steady state and the ``simulate`` entry point.
Imports the model only; knows nothing of lab files."""
