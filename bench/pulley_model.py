#!/usr/bin/env python3
"""
Monte Carlo of the robot model: pulleys estimated with the point-anchor model vs the pulley model.

Run ``python bench/pulley_model.py [--poses 100] [--draws 400] [--seed 0] [--write]``
from the repository root.  The robot is ``config/four_cable_pulleys.yaml``: the
4-cable frame of ``config/four_cable_robot.yaml`` with a 3 cm pulley on every
cable.  At random poses of its workspace (orientations within +-0.5 rad) the
readings are simulated on the pulley model (lengths and angles, the YAML's
noise: 5 mm, 1 deg), and estimated by ``estimate(..., method='fusion')`` twice:
with the robot file (the pulley model) and with the same file without the
pulleys (point anchors at the pulley centres, today's model).  Reported per
model: the bias (per pose, the mean error over the draws, in the bound's
standard deviations), the RMS errors over the Cramer-Rao bound at the true
pose, the mean NEES (3 when the covariance is honest), the 95 % coverage and
the chi-square test's rejection rate at 1e-3 (the integrity test).
``--write`` puts the table into docs/pulleys.md (between the results markers).

Second table: an uncalibrated robot.  The simulator (``SensorSimulator``) runs
the robot file plus seeded parameter errors (``perturbed_geometry``: anchors 5 mm,
attachments 3 mm, reel offsets 5 cm, scales 0.5 %, angle offsets 3 deg, pulley
radii 5 mm) along the default trajectory; the readings are estimated with the
nominal file (what the accuracy monitor shows of an uncalibrated robot) and with
the true robot's file.
"""

import argparse
import dataclasses
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from cdpm_fk import cramer_rao_bound, estimate, Geometry, wrap_angle  # noqa: E402
from cdpm_fk.core.integrity import chi2_threshold  # noqa: E402

START, END = '<!-- pulley-results:start -->', '<!-- pulley-results:end -->'
START_U, END_U = '<!-- uncalibrated-results:start -->', '<!-- uncalibrated-results:end -->'
UNCALIBRATED = dict(anchor_m=0.005, attachment_m=0.003, length_offset_m=0.05,
                    length_scale=5e-3, angle_offset_rad=np.deg2rad(3.0), pulley_radius_m=0.005)
CHI2_95_3 = 7.814727903251178


def monte_carlo(g, *, poses, draws, seed):
    """
    Simulate ``draws`` noisy readings at ``poses`` random poses of ``g`` and estimate them.

    Returns a dict of per-model results (``'pulley'``: the robot file,
    ``'point'``: the same file without pulleys).
    """
    rng = np.random.default_rng(seed)
    (x0, x1), (y0, y1) = g.workspace
    P = np.column_stack([rng.uniform(x0, x1, poses), rng.uniform(y0, y1, poses),
                         rng.uniform(-0.5, 0.5, poses)])
    truth = np.repeat(P, draws, axis=0)
    L, T = g.inverse_kinematics(truth)
    L = g.reported_lengths(L) + rng.standard_normal(L.shape) * g.length_stddev
    T = wrap_angle(T + rng.standard_normal(T.shape) * g.angle_stddev)
    bound = cramer_rao_bound(g, P)                                   # (poses, 3, 3)
    models = {'pulley': g, 'point': dataclasses.replace(g, pulley_radius=0.0)}
    out = {}
    for name, model in models.items():
        t0 = time.perf_counter()
        est = estimate(model, L, T, fault_exclusion=False)
        seconds = time.perf_counter() - t0
        e = est.pose - truth
        e[:, 2] = wrap_angle(e[:, 2])
        ok = est.valid
        C = est.covariance
        nees = np.full(len(e), np.nan)
        nees[ok] = np.einsum('ki,kij,kj->k', e[ok], np.linalg.inv(C[ok]), e[ok])
        eb = e.reshape(poses, draws, 3)
        bias = np.nanmean(eb, axis=1)                                # (poses, 3)
        sd_pos = np.sqrt(bound[:, 0, 0] + bound[:, 1, 1])
        sd_phi = np.sqrt(bound[:, 2, 2])
        dof = est.dof
        thr = chi2_threshold(dof, 1e-3)
        sq_pos = (e[:, 0] ** 2 + e[:, 1] ** 2)[ok]
        sq_phi = e[ok, 2] ** 2
        m = int(np.count_nonzero(ok))
        out[name] = dict(
            valid=float(np.mean(ok)),
            # standard errors (delta method: sd(sqrt(mean)) / sqrt(mean) = sd / (2 mean sqrt m))
            se_pos=float(0.5 * np.std(sq_pos) / (np.mean(sq_pos) * np.sqrt(m))),
            se_phi=float(0.5 * np.std(sq_phi) / (np.mean(sq_phi) * np.sqrt(m))),
            se_nees=float(np.nanstd(nees) / np.sqrt(m)),
            rms_pos=float(np.sqrt(np.nanmean(e[:, 0] ** 2 + e[:, 1] ** 2))),
            rms_phi=float(np.sqrt(np.nanmean(e[:, 2] ** 2))),
            bound_pos=float(np.sqrt(np.mean(sd_pos ** 2))),
            bound_phi=float(np.sqrt(np.mean(sd_phi ** 2))),
            bias_pos=float(np.sqrt(np.mean(bias[:, 0] ** 2 + bias[:, 1] ** 2))),
            bias_phi=float(np.sqrt(np.mean(bias[:, 2] ** 2))),
            bias_pos_max_sd=float(np.max(np.hypot(bias[:, 0], bias[:, 1]) / sd_pos)),
            nees=float(np.nanmean(nees)),
            cover95=float(np.nanmean(nees <= CHI2_95_3)),
            reject=float(np.mean(est.chi2 > thr)),
            us_per_estimate=1e6 * seconds / len(e))
    return out


def table(res, *, poses, draws, seed):
    """Markdown table of :func:`monte_carlo` results, with the command that made it."""
    lines = [f'Command: `python bench/pulley_model.py --poses {poses} --draws {draws} '
             f'--seed {seed} --write` ({poses} poses x {draws} draws = {poses * draws} '
             f'estimates per model; robot `config/four_cable_pulleys.yaml`, 3 cm pulleys, '
             f'noise 5 mm / 1 deg).', '',
             '| model | RMS pos [mm] | bound pos [mm] | RMS/bound pos | RMS phi [mrad] | '
             'bound phi [mrad] | RMS/bound phi | bias pos [mm] (max, bound sd) | '
             'bias phi [mrad] | NEES | 95 % coverage | chi2 test rejects |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    for name, label in (('point', 'point anchors (today)'), ('pulley', 'pulley model')):
        r = res[name]
        rp, ra = r['rms_pos'] / r['bound_pos'], r['rms_phi'] / r['bound_phi']
        lines.append(
            f'| {label} | {1e3 * r["rms_pos"]:.3f} | {1e3 * r["bound_pos"]:.3f} | '
            f'{rp:.3f} +- {r["se_pos"] * rp:.3f} | '
            f'{1e3 * r["rms_phi"]:.3f} | {1e3 * r["bound_phi"]:.3f} | '
            f'{ra:.3f} +- {r["se_phi"] * ra:.3f} | '
            f'{1e3 * r["bias_pos"]:.3f} ({r["bias_pos_max_sd"]:.2f}) | '
            f'{1e3 * r["bias_phi"]:.3f} | {r["nees"]:.3f} +- {r["se_nees"]:.3f} | '
            f'{100 * r["cover95"]:.1f} % | '
            f'{100 * r["reject"]:.2f} % |')
    lines += ['', 'Bias: per pose the mean error over its draws; the column gives the RMS '
              'of it over the poses, and in brackets the largest one in standard deviations '
              'of the bound (position); with no bias the largest of the poses is a few '
              f'times 1/sqrt({draws}) = {1 / np.sqrt(draws):.2f}. +-: one standard error of '
              'the Monte Carlo. Expected with an honest model: RMS/bound 1, NEES 3, '
              'coverage 95 %, rejections 0.1 %.']
    return '\n'.join(lines)


def uncalibrated(g, *, seed, samples=2000):
    """
    Simulate ``g`` plus seeded parameter errors; estimate with ``g`` and with the truth.

    Returns a markdown table (RMS error, bound, mean error, NEES) of both files.
    """
    from cdpm_fk.sim.simulation import perturbed_geometry, SensorSimulator
    true = perturbed_geometry(g, seed=seed, **UNCALIBRATED)
    sim = SensorSimulator(g, seed=seed, true_geometry=true)
    out = sim.run(np.arange(samples) * 0.01)
    truth = out['pose']
    lines = [f'Command: `python bench/pulley_model.py --write` (uncalibrated part: robot '
             f'errors seed {seed}, {samples} samples of the default trajectory at 100 Hz).', '',
             '| estimator\'s file | RMS pos [mm] | bound pos [mm] | mean error x, y [mm] | '
             'RMS phi [mrad] | bound phi [mrad] | mean error phi [mrad] | NEES |',
             '|---|---|---|---|---|---|---|---|']
    for label, model in (('nominal (uncalibrated)', g), ('the true robot', true)):
        angles = out['angles'] if model is g else model.arm_to_theta(out['arm_angles'])
        est = estimate(model, out['lengths'], angles, fault_exclusion=False)
        e = est.pose - truth
        e[:, 2] = wrap_angle(e[:, 2])
        nees = np.einsum('ki,kij,kj->k', e, np.linalg.inv(est.covariance), e)
        B = cramer_rao_bound(true, truth)
        lines.append(
            f'| {label} | {1e3 * np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)):.2f} | '
            f'{1e3 * np.sqrt(np.mean(B[:, 0, 0] + B[:, 1, 1])):.2f} | '
            f'{1e3 * e[:, 0].mean():.2f}, {1e3 * e[:, 1].mean():.2f} | '
            f'{1e3 * np.sqrt(np.mean(e[:, 2] ** 2)):.1f} | '
            f'{1e3 * np.sqrt(np.mean(B[:, 2, 2])):.1f} | {1e3 * e[:, 2].mean():.1f} | '
            f'{nees.mean():.2f} |')
    return '\n'.join(lines)


def _put(doc, start, end, text):
    head, rest = doc.split(start, 1)
    _, tail = rest.split(end, 1)
    return head + start + '\n' + text + '\n' + end + tail


def main(argv=None):
    """Run the Monte Carlo, print the table and optionally write it into docs/pulleys.md."""
    ap = argparse.ArgumentParser(description=__doc__.strip().split('\n')[0])
    ap.add_argument('--poses', type=int, default=100)
    ap.add_argument('--draws', type=int, default=400)
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--robot', default='config/four_cable_pulleys.yaml',
                    help='robot YAML (relative to the repository); --write needs the default')
    ap.add_argument('--write', action='store_true', help='write the table into docs/pulleys.md')
    a = ap.parse_args(argv)
    if a.write and a.robot != 'config/four_cable_pulleys.yaml':
        ap.error('--write is for the default robot (docs/pulleys.md)')
    g = Geometry.from_yaml(ROOT / a.robot)
    res = monte_carlo(g, poses=a.poses, draws=a.draws, seed=a.seed)
    text = table(res, poses=a.poses, draws=a.draws, seed=a.seed)
    print(text)
    text_u = uncalibrated(g, seed=11)
    print()
    print(text_u)
    if a.write:
        page = ROOT / 'docs' / 'pulleys.md'
        doc = _put(page.read_text(), START, END, text)
        page.write_text(_put(doc, START_U, END_U, text_u))
    return res


if __name__ == '__main__':
    main()
