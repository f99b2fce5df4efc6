"""``python -m experiments.rl``: the paper's RL experiments, one run per seed."""

from experiments.rl.rl_cmd import app

if __name__ == "__main__":
    app()
