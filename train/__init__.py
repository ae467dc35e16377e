"""pimd-train: the seed's PIM training (PPO + perceptive internal model) on the project's MuJoCo
models, writing checkpoints that pimd-export reads.

Parts: `world` (training model: robot + terrain tiles + PD actuators + sensors), `physics`
(batched stepping behind `PhysicsBackend`), `tiles` (terrain curriculum and height map),
`env` (observations, commands, randomisation, resets), `rewards` (the seed's table), `mirror`
(symmetry operators), `ppo` and `estimator` (the two learners), `runner` (the loop, logs,
checkpoints), `cli` (`pimd-train`)."""
