# @package _global_
# The Panda experiment with the rows left out of the default run for time beside the default rows:
# python eval/evaluate.py experiment=panda_full.
# - settle-ddpm16-prim-tol: learned Settling from 16 DDPM starts (DDPM samples as Settling's starts);
# - settle-mdn4-analytic-tol-verdict4: MDN starts in rounds settled on the analytic energy, picked by the sphere
#   model's verdict, the ceiling of Settling when the constraint is known;
# - settle-mdn4-prim-tol-verdict4 and settle-mdn2nearest2-prim-tol-verdict4: the earlier rows whose extra rounds of
#   starts are triggered by the sphere model's verdict (a geometric test: departures from the strict rule, labelled
#   so in docs/panda.md); their strict column is still the lowest critic energy among every start they settled;
# - settle-nearest4-prim-tol-verdict4: the nearest training demonstrations as the starts (the retrieval trial of
#   docs/panda.md), and settle-nearest4-analytic-tol-verdict1, the same starts on the analytic energy in one round;
# - settle-mdn16-prim-tol: learned Settling from 16 MDN starts, the headline until the start-mix trial of
#   docs/panda.md gave its starts to the MDN and the nearest demonstrations, 8 each.
defaults:
  - panda
  - /method/panda@methods.settle-mdn4-prim-tol-verdict4: settle-mdn4-prim-tol-verdict4
  - /method/panda@methods.settle-mdn4-analytic-tol-verdict4: settle-mdn4-analytic-tol-verdict4
  - /method/panda@methods.settle-mdn2nearest2-prim-tol-verdict4: settle-mdn2nearest2-prim-tol-verdict4
  - /method/panda@methods.settle-nearest4-prim-tol-verdict4: settle-nearest4-prim-tol-verdict4
  - /method/panda@methods.settle-ddpm16-prim-tol: settle-ddpm16-prim-tol
  - /method/panda@methods.settle-nearest4-analytic-tol-verdict1: settle-nearest4-analytic-tol-verdict1
  - /method/panda@methods.settle-mdn16-prim-tol: settle-mdn16-prim-tol
  - _self_

name: panda_full
run: [predict-straight, predict-mse, predict-mdn, sample-mdn, sample-ddpm, sample-ddpm-guided-analytic, sample-flow,
      sample-ibc, settle-mse-prim-tol, settle-mdn16-prim-tol, settle-ddpm16-prim-tol, settle-straight-analytic-tol,
      settle-mse-analytic-tol, settle-mdn4-prim-tol-verdict4, settle-mdn4-analytic-tol-verdict4,
      settle-mdn2nearest2-prim-tol-verdict4, settle-nearest4-prim-tol-verdict4, settle-nearest4-analytic-tol-verdict1,
      settle-mdn8nearest8-prim-tol]
