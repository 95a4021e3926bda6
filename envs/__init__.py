"""The legged-locomotion task suite (dm_control-style) built on torchrl_cmdp's cost terms."""
