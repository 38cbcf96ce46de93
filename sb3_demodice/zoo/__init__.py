"""rl-zoo tooling: experiments (train, enjoy), Optuna tuning, sweeps and plots. Needs the ``[zoo]`` extra.

Nothing is imported here, so ``import sb3_demodice`` stays light: import the submodule you need
(``sb3_demodice.zoo.experiment`` loads rl_zoo3).
"""
