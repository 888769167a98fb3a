"""Evaluation of frozen world-model latents: identifiability probes, open-loop rollout error, GC-IDM planning.

Each level is a console script (`lerobot-psg-probe`, `lerobot-psg-rollout`, `lerobot-psg-plan`) that reads any
LeRobotDataset v3 and compares several encoders side by side; the modules here are the pieces they share.
"""
