"""Watch the acrobatic loop of Eq. (47): an animation of the flight (GIF, or MP4 with ffmpeg).

    python examples/animation.py [--quick] [--out DIR]

The same as ``quadmpc run acrobatic --out DIR --animate``.
"""
import matplotlib

matplotlib.use("Agg")  # write files, open no window

from _common import example_args  # noqa: E402

import quadmpc  # noqa: E402
from quadmpc.animation import write_flight_animation  # noqa: E402
from quadmpc.vehicle import PAPER  # noqa: E402


def main():
    args = example_args(__doc__.splitlines()[0], "examples-out")
    args.out.mkdir(parents=True, exist_ok=True)
    t_final = 1.0 if args.quick else 8.0
    r = quadmpc.run_scenario("acrobatic", "proposed", config=quadmpc.SimConfig(t_final=t_final), windows=[(0, t_final)])
    path, timing = write_flight_animation(r.log, PAPER, args.out / "acrobatic_proposed", title="Eq. (47), proposed",
                                          dpi=40 if args.quick else 80)
    print(f"{path}: {timing.n_frames} frames of {timing.interval_ms} ms "
          f"({'real time' if timing.slowdown == 1.0 else f'{timing.slowdown:.2g}x slower'})")


if __name__ == "__main__":
    main()
