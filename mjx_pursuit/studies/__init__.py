"""The studies: one-off questions about the task and its learners, each a module of
documented functions with a thin script in `scripts/` (argparse and one call).

The top floor, beside `runs/` and `cli.py`: a study may import any floor below it, and
nothing below imports a study. Where a study trains several configs over seeds and
compares them it goes through the one runner, `runs.study.run_study` (its arms, OUT/<arm>/,
study.json, study.md, curves.png); `mjx-pursuit study --arm NAME=METHOD[,FIELD=VALUE...]`
is that runner on the command line, for config sweeps.

- `demonstrations`: MAPPO from scratch against pretraining from a teacher (the paper's
  APF, the improved APF, a trained policy) with the fine-tuning remedies, and why a clone
  stalls (`run_demonstrations`, `diagnose`; scripts/demonstrations.py).
- `density`: MAPPO against BCTD + MAPPO as obstacles get denser (`run_density`;
  scripts/density_sweep.py).
- `bc_ablation`: behaviour cloning of the APF expert with and without the
  inverse-distance features (`run_bc_ablation`; scripts/bc_ablation.py).
- `zero_shot`: one entity policy trained on a scene family, evaluated on held-out scenes
  against APF and specialists (`run_zero_shot`; scripts/zero_shot.py).
- `calibration`: the candidates tried for the task's open numbers and what random, chase
  and APF achieve on each (`run_calibration`; scripts/calibrate.py).
- `penetration`: how deep bodies go into what blocks them (`run_penetration`;
  scripts/penetration.py).
- `slide`: the figure of pursuers sliding round an obstacle (`slide_figure`;
  scripts/slide_figure.py).
- `compare`: whether two run directories hold the same results (`compare_runs`;
  scripts/compare_runs.py).
- `scenes`: the hand-edited scenes the studies share (`box_scene`).
"""
