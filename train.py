"""Train PPO on OMRPathFollow-v0, starting from a policy cloned from the MPC expert.

    python train.py                       # the shipped model's run (see models/README.md)
    python train.py --help                # every option with its default
    python train.py --resume runs/<run>/checkpoints/<checkpoint>.zip

The library behind it is harness.training (the command line) and harness.pipeline (the
stages). Bad options exit 2 before anything is written; SIGINT (Ctrl-C) and SIGTERM save a
checkpoint to resume from (during PPO) and exit 130 and 143; a full or vanished disk exits 1
with the model kept under $TMPDIR.
"""

from harness.signals import run_cli  # the standard library only: installed before the heavy imports


def main(argv: list[str] | None = None) -> int:
    from harness.training import main as train  # torch, SB3, CasADi: after the signal handling

    return train(argv)


if __name__ == "__main__":
    run_cli("train.py", main)
