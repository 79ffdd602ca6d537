"""A Monte-Carlo campaign around a paper scenario on a local Dask cluster (the campaign extra:
pip install 'quadmpc[campaign]').

    python examples/campaign.py [--quick] [--out DIR]

The same as ``quadmpc campaign aggressive-disturbed --runs 20 --out DIR``; run it again and
only the missing flights are flown.
"""
from _common import example_args

from quadmpc.campaign import format_summary, run_campaign


def main():
    args = example_args(__doc__.splitlines()[0], "examples-out/campaign")
    result = run_campaign("aggressive-disturbed", runs=2 if args.quick else 20, controllers=("proposed",),
                          workers=1 if args.quick else None, out=args.out,
                          t_final=2.0 if args.quick else None, plots=not args.quick, quiet=True)
    print(format_summary(result))


if __name__ == "__main__":  # Dask's worker processes import this file: no campaign then
    main()
