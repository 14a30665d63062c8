"""Circle-formation control (issue 5): three robots swim clockwise on a circle around a target and
hold, in turn, an equilateral, an isosceles right and a 30-60-90 triangle.

env (pure gymnax-style reset/step, local per-robot observations, noise "none" | "full"), ppo (PPO in
pure JAX: make_train(config) -> train(key)), baseline (Sepulchre-Paley-Leonard circle law with gap
regulation through speed), evaluate (the DESIGN.md protocol), demo (mp4), bench, cli.
Importing this package does nothing heavy.
"""
