"""What a training script needs around the losses: run folders and metrics
(:mod:`~torchrl_cmdp.training.runs`), typed configs as command lines and ``config.json``
(:mod:`~torchrl_cmdp.training.configs`), safe checkpoints (:mod:`~torchrl_cmdp.training.checkpoint`),
policy export to TorchScript / ONNX (:mod:`~torchrl_cmdp.training.export`) and the headless
renderer choice (:mod:`~torchrl_cmdp.training.headless`). Import the submodules directly (the
export module pulls in ONNX tooling only when used).
"""
