"""Command ``identify``: test bag(s) and test kind in, subject profile YAML and report out.

Examples
--------
``identify pendulum bags/simulated/pendulum --prior paraplegic_t10 -o subject.yaml``
then ``identify isometric bags/simulated/isometric_knee_extensor --prior subject.yaml -o
subject.yaml`` chains the tests: each run starts from the previous profile.

Exit status: 0 profile written; 1 bad input (missing bag or topic, no excitation, fit not
converging; the message names the problem); 3 some parameters are not identifiable (they are
named; nothing is written unless ``--accept-partial``, which keeps their prior values).
"""

import argparse
import sys
import warnings
from pathlib import Path

from fes_model.conventions import MUSCLE_NAMES
from fes_model.identification.activation import ActivationSettings, identify_activation
from fes_model.identification.bags import read_recording
from fes_model.identification.fitting import IdentificationError, NotIdentifiableWarning
from fes_model.identification.isokinetic import IsokineticSettings, identify_isokinetic
from fes_model.identification.isometric import IsometricSettings, identify_isometric
from fes_model.identification.pendulum import PendulumSettings, identify_pendulum
from fes_model.identification.profile_io import apply_results, save_profile
from fes_model.identification.report import write_report
from fes_model.profile import ProfileError, load_profile

KINDS = ('pendulum', 'isometric', 'activation', 'isokinetic')
EXIT_BAD_INPUT = 1
EXIT_NOT_IDENTIFIABLE = 3


def build_parser():
    """Argument parser of ``identify``."""
    p = argparse.ArgumentParser(
        prog='identify', description='Identify subject model parameters from recorded test '
        'bags (pendulum: passive moments and damping; isometric: max torque and torque-angle; '
        'activation: pole, delay, recruitment threshold and saturation from ramps/steps; '
        'isokinetic: torque-velocity slope b1 and eccentric bound max_factor).')
    p.add_argument('kind', choices=KINDS, help='test kind')
    p.add_argument('bags', nargs='+', help='test bag directories (rosbag2 MCAP)')
    p.add_argument('--prior', default='paraplegic_t10',
                   help='starting profile: name in config/subjects or a YAML path')
    p.add_argument('-o', '--output', required=True, help='output subject profile (.yaml)')
    p.add_argument('--name', help='name of the output profile (default: the prior name + '
                   '_identified)')
    p.add_argument('--report-dir', help='directory of the report YAML and figure (default: '
                   'next to the output)')
    p.add_argument('--accept-partial', action='store_true',
                   help='write the profile even if some parameters are not identifiable '
                   '(their prior values are kept)')
    p.add_argument('--free', nargs='*', help='pendulum: dotted parameters to fit instead of '
                   'the defaults, e.g. passive.knee.c2_per_rad')
    p.add_argument('--fix', nargs='*', default=[], help='pendulum: dotted parameters to keep')
    p.add_argument('--fit-inertia', action='store_true',
                   help='pendulum: also fit the segment inertias')
    p.add_argument('--cutoff-hz', type=float, default=8.0,
                   help='pendulum: low-pass cut-off before differentiation, Hz')
    p.add_argument('--muscle', choices=MUSCLE_NAMES,
                   help='activation, isokinetic: muscle to identify (default: the stimulated '
                   'one)')
    p.add_argument('--voluntary', action='store_true',
                   help='isometric: excitation 1 wherever the muscle is marked active')
    p.add_argument('--leg-state-topic', help='LegState topic (default /fes/leg_state)')
    p.add_argument('--stimulation-topic',
                   help='StimulationCommand topic (default /fes/stimulation/delivered)')
    return p


def _identify(args, prior, recordings):
    if args.kind == 'pendulum':
        settings = PendulumSettings(cutoff_hz=args.cutoff_hz,
                                    free=tuple(args.free) if args.free else None,
                                    fix=tuple(args.fix), fit_inertia=args.fit_inertia)
        return [identify_pendulum(recordings, prior, settings)]
    if args.kind == 'isometric':
        return [identify_isometric(recordings, prior,
                                   IsometricSettings(assume_full_excitation=args.voluntary))]
    muscle = MUSCLE_NAMES.index(args.muscle) if args.muscle else None
    if args.kind == 'isokinetic':
        return [identify_isokinetic(recordings, prior, IsokineticSettings(muscle=muscle))]
    return [identify_activation(rec, prior, ActivationSettings(muscle=muscle))
            for rec in recordings]


def run(argv=None):
    """Run the command; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        prior = load_profile(args.prior)
        recordings = [read_recording(b, leg_state_topic=args.leg_state_topic,
                                     stimulation_topic=args.stimulation_topic)
                      for b in args.bags]
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', NotIdentifiableWarning)
            results = _identify(args, prior, recordings)
        name = args.name or (prior.name if prior.name.endswith('_identified')
                             else f'{prior.name}_identified')
        profile = apply_results(prior, results, name=name)
    except (IdentificationError, ProfileError, ValueError) as err:
        print(f'identify: error: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    out = Path(args.output)
    report_dir = Path(args.report_dir) if args.report_dir else out.parent
    for r in results:
        print(r.summary())
    missing = sorted({n for r in results for n in r.not_identifiable})
    stem = f'{out.stem}_{args.kind}'
    if missing and not args.accept_partial:
        write_report(results, report_dir, stem, None, str(prior.source))
        print('identify: error: not identifiable from these data: ' + ', '.join(missing)
              + '. Record a test with more excitation of them, fix them (--fix), or pass '
              '--accept-partial to keep their prior values. No profile written; report in '
              f'{report_dir}', file=sys.stderr)
        return EXIT_NOT_IDENTIFIABLE
    header = [f'Identified from {args.kind} test bag(s): ' + ', '.join(args.bags),
              f'Prior (initial guesses, unidentified values): {prior.source}']
    header += [f'{r.test_kind}: R^2 = {r.r_squared:.4f}, RMS residual {r.rmse:.3g} '
               f'{r.signal_unit}' for r in results]
    if missing:
        header.append('NOT identifiable, prior kept: ' + ', '.join(missing))
    try:
        save_profile(profile, out, header)
    except (IdentificationError, ProfileError, OSError) as err:
        print(f'identify: error: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    yaml_path, fig_path = write_report(results, report_dir, stem, out, str(prior.source))
    for r in results:
        for w in r.warnings:
            print(f'identify: warning: {w}', file=sys.stderr)
    print(f'identify: wrote {out}, {yaml_path}, {fig_path}')
    return 0


def main(argv=None):
    """Console entry point (``identify``)."""
    sys.exit(run(argv))


if __name__ == '__main__':
    main()
