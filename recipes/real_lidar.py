"""Recipe: the lidar-only model for real LiDAR, fine-tuned on real nuScenes drives; validation and held-out test.

Experiment layer: it uses the product (loaders, pipeline, training) and nothing imports it.

    python recipes/real_lidar.py cache  --out cache/real-lidar           # voxel rows of the four training/validation scenes
    python recipes/real_lidar.py train  --cache cache/real-lidar --out runs/real-lidar --epochs 8
    python recipes/real_lidar.py select --run runs/real-lidar            # the pseudo-revisit rule (RULE below)
    python recipes/real_lidar.py stability --run runs/real-lidar
    python recipes/real_lidar.py cells --out runs/real-lidar-cell-r5     # rounds 2-5: the fixed-grid cell sampling
    python recipes/real_lidar.py select --run runs/real-lidar-cell-r5 --skip-shipped --out runs/real-lidar-cell-r5/select.json
    python recipes/real_lidar.py stability --run runs/real-lidar-cell-r5 --out runs/real-lidar-cell-r5/stability.json
    python recipes/real_lidar.py verify --out runs/real-lidar-verify.json   # verification on the validation
    python recipes/real_lidar.py calibrate --out docs/results/verify/real-calibration   # real thresholds
    python recipes/real_lidar.py rendered --out docs/results/real-rendered-validation/shipped.json  # re-rendered queries
    python recipes/real_lidar.py tune-cache --out cache/real-tune      # round 6: rendered revisits for training
    python recipes/real_lidar.py tune --cache cache/real-tune --out runs/real-tune-hardest --positive hardest  # --epochs 12: round 7
    python recipes/real_lidar.py tune --cache cache/real-tune --out runs/real-tune-m01 --epochs 4 --margin 0.1 --threads 2  # round 8
    python recipes/real_lidar.py tune --cache cache/real-tune --out runs/real-tune-nce10 --loss infonce --temperature 0.1  # round 9
    python recipes/real_lidar.py tune --cache cache/real-tune --out runs/real-tune-nce30 --loss infonce --temperature 0.3 --epochs 12  # round 10
    python recipes/real_lidar.py tune --cache cache/real-tune --out runs/real-tune-nce100 --loss infonce --temperature 1.0  # round 10
    python recipes/real_lidar.py separation --run runs/real-tune-nce10 runs/real-tune-nce30 --out runs/real-tune-separation-r9.json
    python recipes/real_lidar.py select-rendered --candidate runs/real-tune-nce30/model-ep5-d24.pt runs/real-tune-nce30/model-ep6-d24.pt \
        --out runs/real-tune-select-r9.json    # only those that passed the gate; round 10 likewise with --candidate
    python recipes/real_lidar.py tuple-gaps --cache cache/real-tune --candidate runs/real-tune-nce30/model-ep8-d24.pt \
        runs/real-tune-hardest/model-ep6-d24.pt --out docs/results/real-tune/tuple-gaps.json   # probe: why collapse
    python recipes/real_lidar.py fidelity --out docs/results/real-views/fidelity.json   # probe: re-rendered scans
    python recipes/real_lidar.py fidelity --model runs/real-tune-nce30/model-ep8-d24.pt \
        --out docs/results/real-views/fidelity-round10.json    # the same probe on a candidate (round 6 likewise)
    python recipes/real_lidar.py road-agreement --out docs/results/real-poses/road.json  # side frames' road, by pose treatment
    python recipes/real_lidar.py street-cache --out cache/real-streets    # round 11: boulevard towns + real scenes
    python recipes/real_lidar.py tune --cache cache/real-streets --out runs/streets-triplet  # round 11 (and --loss infonce
        #   --temperature 0.3 --out runs/streets-nce30), then finish --draws 24, separation, stability on epochs 3, 6
    python recipes/real_lidar.py street-select --candidate runs/streets-*/model-ep{3,6}-d24.pt --out runs/streets-select.json
    python recipes/real_lidar.py draw-gaps --cache cache/real-streets --out docs/results/real-streets/draw-gaps.json
    python recipes/real_lidar.py street-centre --machine "AMD EPYC, AVX2" --out docs/results/real-streets/street-centre.json
    python recipes/real_lidar.py tune --cache cache/real-streets --out runs/streets-nce30-d4 --loss infonce \
        --temperature 0.3 --train-draws 4 --tuples 120 --epochs 4 --threads 2    # round 12 (epochs 2, 4)
    python recipes/real_lidar.py views --out docs/results/real-views/validation.json    # map views, validation
    python recipes/real_lidar.py views-heldout --out docs/results/real-views/heldout.json  # held-out, once
    python recipes/real_lidar.py finish --run runs/real-tune-hardest --draws 24
    python recipes/real_lidar.py select-rendered --run runs/real-tune-hardest runs/real-tune-best --out runs/real-tune-select.json
    python recipes/real_lidar.py stability --model runs/real-tune-hardest/model-ep6-d24.pt --out runs/real-tune-stability.json
    python recipes/real_lidar.py separation --run runs/real-tune-m01 --out runs/real-tune-separation-r8.json  # rounds 7-8's gate
    python recipes/real_lidar.py ship --candidate runs/real-lidar-cell-r5/model-cell1.0.pt --round "round 5" \
        --select runs/real-lidar-cell-r5/select.json --stability runs/real-lidar-cell-r5/stability.json
    # the held-out test, once for the selected model (written to gspr/models/lidar-only.pt):
    gspr eval run --data ../shared/data/real_nuscenes_lidar --lidar-to-ego ../shared/data/nuscenes_mini_frame/frame.json \
        --db-traversals scene-0002,scene-0001,scene-0005,scene-0006,scene-1072 --query-traversals scene-0004 \
        --db-spacing 0.1 --query-spacing 0.1 --methods lidar-only,scancontext \
        --cache cache/real-nuscenes --out docs/results/real-nuscenes

RULE (written before any candidate was scored on validation, amended at 14:55 UTC before run B was scored):
validation = scenes 0006 and 1072, never trained on. Queries are their odd keyframes' 3-frame windows seen from a
virtual ego 7 m to the left and turned 180 degrees (the shape of the real revisit: the opposite direction, one
carriageway over); the database is the even keyframes of all four scenes 0001, 0005, 0006, 1072 as driven.
Candidates: every epoch of run A (real scenes 0001 + 0005) and run B (the same plus the simulated towns of
``sim``, with position noise), and the shipped weights under the stable sampling (model-ep0), also with four
headings (runs/real-lidar-h4) and with clouds centred in x, y (runs/real-lidar-c; these two added at 15:31 UTC
before either was scored; at 15:38 UTC, before they were scored, the centred variant of every other epoch file
of runs A and B that was not yet collapsing (A epoch 1 as model-ep1, B epochs 1 and 2 as model-ep11 and model-ep12
in runs/real-lidar-c)). Among candidates
that meet the stability target (1 cm jitter <= 0.1 x the next keyframe's distance, the protocol of
``stability``, on scene 0001), the one with the most top-1 hits at 9 m is selected (ties: more top-10 hits, then
the earlier epoch); with none meeting it, the most top-1 hits. The shipped model is replaced only by a candidate
with more top-1 hits than the shipped weights. Scenes 0002 and 0004 are never read by cache, train, select or
stability; ``gspr eval run`` (above) scores them once for the selected candidate.

RULE, round 2 (written 2026-12-18 17:45 UTC, before any of its candidates was scored on validation or held-out):
the shipped weights under the cell sampling (``VoxelConfig.sampling = "cell"``, ``ModelConfig.pool_order =
"cell"``: one fixed voxel grid, rows ranked by their voxel's cell) at grid edges 0.8, 0.9 and 1.0 (``cells``
writes them, 8 pooling draws). Stability is now measured on windows without annotated boxes, as a vehicle uploads
them and as ``shared/tools/stability_check.py`` builds them. Among candidates that meet the stability target, the
one with the most top-1 hits on the validation above is selected (ties: more top-10 hits, then the smaller edge).
It replaces the shipped settings if it has at least as many top-1 hits as the shipped model (32 of 38);
otherwise the shipped settings stay. The held-out test is then scored once for it.
Outcome: every candidate met the stability target (ratios 0.04-0.08) but none reached 32 top-1 hits (14-16):
the shipped settings stayed, the held-out test was not scored. Diagnosis on validation (not candidates): the cell
ranking at either stage alone kept 30-31 hits, and with both stages the hits ranged 14-33 over three seeds, so
the one voxel subset every scene shares in the ego frame decides too much.

RULE, round 3 (written 2026-12-18 18:20 UTC, before any of its candidates was scored): as round 2, but each of
the 8 pooling draws keeps its own ``points`` rows of the whole voxel sample (``ModelConfig.input_rows``;
``sample_size`` = ``target_voxels``), so the draws average over the voxel subset too. Same edges, same
selection and replacement rule.
Outcome: all stable (ratios 0.056-0.065), 12-17 top-1 hits: the shipped settings stayed, held-out not scored. In
diagnosis the 0.9 edge with 24 draws scored 34 of 38 (eight draws are too few: every scene shares the same
eight subsets, and their common error favours windows laid out alike in the ego frame).

RULE, round 4 (written 2026-12-18 18:35 UTC; the first candidate's validation was seen before it, the second's
not): round 3's settings with 24 pooling draws at edges 0.9 and 1.0. Same selection and replacement rule.
Outcome: 16 and 18 of 38 top-1 hits (edges 0.9, 1.0; stability not measured, neither could replace the
shipped settings): the shipped settings stayed. Edge 0.9 did not score the 34 of the diagnosis: ``cell_config`` built the candidates
from the fast-cpu preset, which leaves ``centre_xy`` off, while the diagnosis and the shipped model centre each
cloud in x, y. Rounds 2-4 all scored ego-centred candidates.

RULE, round 5 (written 2026-12-24 01:41 UTC, before its candidates were scored; round 4's 0.9 candidate with
``centre_xy`` on is the diagnosis above, 34 of 38, so that one's validation was seen): round 4's candidates built
from the shipped model's configuration (``cell_config(shipped.config, edge)``: clouds centred in x, y), 24
pooling draws, edges 0.9 and 1.0. Same selection and replacement rule as round 2.
Outcome: both stable (ratios 0.069 and 0.035); edge 0.9 34 of 38 top-1 (38 top-10), edge 1.0 36 of 38 (38):
edge 1.0 selected and shipped (``ship``), the held-out test scored once for it.

RULE, verification's neighbour search (written 2026-12-24 04:11 UTC, before the held-out pair was scored with
it): the candidate is gspr.verify's neighbour search with the settings fixed in its design before any score
(``VerifyConfig``: 4 places at most, within 10 m, from the best 2 verified poses, only places nearer than any
place verified so far). It becomes the default of the service and ``gspr eval run --verify`` if, on both
validation sets, the sim validation town 7 (``data/val-s7``, k = 10) and this recipe's real pseudo-revisit
(``verify``, the validation of RULE, without boxes), the verified AR@1 and AR@10 do not fall and the median pose
error stays within 0.3 m. The held-out pair is then scored once, with the command of
``docs/results/verify/real-nuscenes`` (its default ``--neighbours 4``), and reported whatever it gives; the
default does not depend on that figure.
Outcome: both validation sets kept their verified AR@1 (town 7 95.7, pseudo-revisit 100.0); town 7's verified
AR@10 rose from 95.7 to 100; pose error unchanged (``docs/results/verify/neighbour-search``): adopted. The
held-out pair, scored once: verified AR@1 100.0 (was 75.0), ``docs/results/real-nuscenes``.

RULE, real verification thresholds (written 2026-12-24 04:26 UTC, before the held-out pair was scored with
them): ``calibrate`` applies gspr.eval.verify's calibration rule to real data only: mapped = the validation
scenes' pseudo-revisits against the whole database above, unmapped = scenes 0006 + 1072's queries against a
database of 0001 + 0005 only, and the reverse. The held-out pair is then scored once with these thresholds (the
neighbour-search command above with ``--verify-thresholds`` naming them) and its verdicts reported whatever they
are; the service's maps keep the thresholds their operators store.
Outcome (``docs/results/verify/real-calibration``): 38 of 38 mapped right, best fitness of the 76 unmapped queries
below 0.18: ``unknown_fitness`` 0.184, ``confident_fitness`` 0.596 (the lowest mapped fitness). The held-out pair,
scored once (``docs/results/verify/real-nuscenes-real-thresholds``): 12 of 12 ``ambiguous``, none ``unknown``,
none ``confident``: no real revisit passes the confident test that every pseudo-revisit (sweeps of one moment)
passed.

RULE, faster registration (written 2026-12-24 09:01 UTC, before either validation set or the held-out pair was
scored with it): the candidate is gspr.verify.register with three changes whose settings were fixed before any
score: ICP stages stop when fitness and inlier RMSE change by less than 1e-4 between iterations (Open3D's
default 1e-6 ran oscillating stages to their iteration cap), the bird's-eye correlation pads its FFT only as far
as the 12 m largest offset needs and keeps a query's rotated spectra per yaw, and the coarse seeds are compared
by the last ICP stage's own fitness instead of a second kd-tree pass. It replaces the current registration if,
on both validation sets (town 7, ``data/val-s7``, with the neighbour-search command of
``docs/results/verify/neighbour-search/val-s7-on``; this recipe's ``verify``), the verified AR@1 and AR@10 do not
fall and the median pose error does not rise by more than 0.05 m, and ``bench/verify.py`` on town 7, run side by
side with the current code on one machine, gives a lower median for k = 10. The held-out pair is then scored
once with the command of ``docs/results/real-nuscenes`` and reported whatever it gives.
Outcome (``docs/results/verify/fast-registration``): town 7 verified AR@1 / AR@10 95.7 / 100 both ways, every
verdict and the median pose error (0.009 m) unchanged, 481 to 391 ms per query in ``gspr eval``; the
pseudo-revisit 100 / 100 both ways, median pose error 0.143 to 0.144 m; ``bench/verify.py`` median lower in each
of three side-by-side rounds (cold 411 / 443 / 583 ms before, 386 / 386 / 394 after): adopted. The held-out pair,
scored once: verified AR@1 100.0 and pose error 0.214 m median, as before (``docs/results/real-nuscenes``).

RULE, refinement cascade (written 2026-12-24 11:20 UTC, before either validation set or the held-out pair was
scored with it): the candidate is gspr.verify with a cascade: every retrieval candidate gets the global
initialisation and the coarse ICP as now, and is scored at its coarse pose on the full clouds; only the
candidates whose fitness there is within ``VerifyConfig.refine_margin`` = 0.15 of the query's best get the fine
ICP (and the full-resolution normals it needs); the rest keep their coarse pose and score, marked unrefined.
Neighbour-search registrations are always refined. The margin was fixed from one probe on town 7 (the 20
queries of ``bench/verify.py``, current code): 40 of 200 candidates within it, and no query where a candidate
outside it ends, once refined, within ``min_margin`` (0.1) of the best. It replaces the current verification if,
on both validation sets (town 7 with the neighbour-search command of ``docs/results/verify/fast-registration``,
and this recipe's ``verify``), the verified AR@1 and AR@10 do not fall and the median pose error does not rise by
more than 0.05 m, and ``bench/verify.py`` on town 7, run side by side with the current code on one machine,
gives a lower median for k = 10, both cold and with its places prepared. The held-out pair is then scored once
with the command of ``docs/results/real-nuscenes`` and reported whatever it gives.
Outcome (``docs/results/verify/cascade``): town 7 verified AR@1 / AR@5 / AR@10 95.7 / 100 / 100 as before, and
every query's verdict, top fitness and top distance identical (median pose error 0.009 m); the pseudo-revisit
100 / 100 / 100 as before, median pose error 0.144 m unchanged; ``bench/verify.py`` lower in each of three
side-by-side rounds (cold 413 / 392 / 455 ms before, 260 / 259 / 280 after; prepared 313 / 302 / 361 before,
232 / 200 / 219 after): adopted. The held-out pair, scored once: verified AR@1 100.0, every query's answer
identical, pose error 0.214 m median (``docs/results/real-nuscenes``).

RULE, round 6 (written 2026-12-24 13:36 UTC, before any of its candidates was trained or scored): real revisits
for training. ``tune-cache`` writes every keyframe window of the four scenes as driven, without boxes, and for
the training scenes 0001 and 0005 each window rendered (as ``rendered`` does) from TUNE_VARIANTS = 4 virtual
vehicles moved 3-9 m to either side, up to 2 m along and turned to any heading, over the map of all that scene's
keyframes. Candidates: every epoch file of two runs of ``tune`` from the shipped weights under the shipped
settings (cell sampling at 1.0, centred clouds): ``runs/real-tune-hardest`` (``--positive hardest``) and
``runs/real-tune-best`` (``--positive best``), 6 epochs of 150 tuples, learning rate 3e-5, any-heading yaw
augmentation, 1 cm position noise, seed 0, each epoch file given the shipped 24 pooling draws (``finish --draws
24``). Validation: ``select-rendered``, the re-rendered pseudo-revisit of ``rendered`` (scenes 0006 and 1072
only, 38 queries, 9 m); the candidate with the most top-1 hits is selected (ties: more top-10 hits, then the
earlier epoch, then the hardest run), provided it meets the stability target (``stability --model``, scene 0001,
ratio <= 0.1; otherwise the next one in that order). It replaces the shipped lidar-only model only with more
top-1 hits than the shipped model and at least as many top-10 hits, both in the same ``select-rendered`` run.
The held-out pair is then scored once for the selected candidate with the command of
``docs/results/real-nuscenes`` and reported whatever it gives; that figure decides nothing.
Outcome (``docs/results/real-tune``): the shipped model 11 top-1 / 32 top-10 of 38; the hardest run 14 / 34,
15 / 32, 15 / 33, 13 / 31, 15 / 32 and 17 / 31 after epochs 1-6, the best run 6 / 30, 7 / 24, 8 / 27, 11 / 31,
5 / 20, 4 / 17. Selected: hardest epoch 6 (stability ratio 0.044); not shipped, with fewer top-10 hits than the
shipped model. The held-out pair, scored once for it: AR@1 / AR@5 / AR@10 0.0 / 16.7 / 16.7 at 9 m (shipped
16.7 / 66.7 / 75.0), verified AR@1 25.0 (shipped 100). Its stability ratio was small only because training had
shrunk every distance (squared: jitter 4.9e-6, next keyframe 1.1e-4; shipped 1.5e-3 and 0.042).

RULE, round 7 (written 2026-12-24 14:29 UTC, after round 6's hardest-run figures were seen and before any of
this round's candidates was trained or scored): the hardest run of round 6 continued to 12 epochs (``tune
--epochs 12``, resumed from its epoch-6 checkpoint, every other setting the same). Candidates: its epoch files
7-12 with 24 draws. Selection, stability and replacement as in round 6, against the shipped model in the same
``select-rendered`` run (``--out runs/real-tune-select-r7.json``); the held-out pair scored once for the selected
candidate, reported whatever it gives. Amended at 14:55 UTC, before any of its candidates was scored: round 6's
selected candidate (hardest, epoch 6) passed the stability ratio (0.044) only because it had shrunk every
distance (1 cm of jitter 4.9e-6, the next keyframe 1.1e-4, squared), so a candidate must first keep drives apart
as ``tests/data/test_real_descriptor.py`` asserts of the shipped model (``separation``: scene 0001's windows 10-15
against scene 1072's 10-13, the nearest other-drive pair more than 0.05 farther than the farthest consecutive
pair); only those that do are scored on validation.
Outcome: none passed (``docs/results/real-tune/round6-7-separation.json``: margins 3.7e-4 to 5.0e-4, shipped
0.17); none scored on validation, the shipped model stays, the held-out pair not scored.

RULE, round 8 (written 2026-12-24 15:01 UTC, after rounds 6 and 7, before any of its candidates was trained or
scored): round 6's hardest run with the triplet margin 0.1 instead of 0.5 (``tune --margin 0.1``), 4 epochs, in
``runs/real-tune-m01``. Rounds 6 and 7 shrank every descriptor distance (their loss sat at the margin, the value
of a collapsed embedding): the shipped model keeps consecutive windows 0.04 and other drives 0.22 apart, so a
margin of 0.5 on squared distances asks for more than it has and collapse is the cheaper answer. Candidates: its
epoch files 1-4 with 24 draws; the separation gate of round 7 first, then selection, stability and replacement as
in round 6 (``select-rendered --out runs/real-tune-select-r8.json``, the shipped model in the same run); the
held-out pair scored once for the selected candidate, reported whatever it gives.
Outcome: none passed the gate (``docs/results/real-tune/round8-separation.json``: margins 8.2e-4 to 3.4e-3); the
shipped model stays, the held-out pair not scored. Both rounds' first-epoch mean loss was above the margin
(0.526 at 0.5, 0.126 at 0.1), the value of an embedding collapsed to one point, so shrinking the embedding lowered
it; and the distances matched round 6's epoch for epoch to three digits, as they do while every tuple's hinge is
active (the lazy triplet loss's gradient then does not depend on the margin, and Adam takes the same steps).

RULE, round 9 (written 2026-12-24 16:37 UTC, after rounds 6-8 and before any of its candidates was trained or
scored): round 6's hardest run with the InfoNCE loss of ``gspr.gdg.loss`` instead of the lazy triplet (``tune
--loss infonce``), where an embedding collapsed to one point costs log 7 instead of sitting at the minimum the
triplet reaches by collapsing. Two temperatures, fixed now: ``runs/real-tune-nce10`` (``--temperature 0.1``) and
``runs/real-tune-nce30`` (``--temperature 0.3``), 6 epochs of 150 tuples each, every other setting as round 6.
Amended at 16:40 UTC, three minutes into training, before any epoch ended or anything was scored: the second
temperature was 0.03. ``tests/gdg/test_loss.py`` then showed that where a tuple's positive is farther than its
nearest negative, InfoNCE's optimum is not collapse but a finite scale that shrinks with the temperature (squared
distances of the order of it), so 0.03 would fail the absolute separation gate by construction; 0.3 replaced it.
Candidates: their epoch files 1-6 with 24 draws (``finish --draws 24``). Each must first pass round 7's separation
gate (margin > 0.05), then the stability target (ratio <= 0.1); among those, ``select-rendered`` (the shipped
model in the same run, ``--out runs/real-tune-select-r9.json``) selects the most top-1 hits (ties: more top-10
hits, then the earlier epoch, then temperature 0.1). It replaces the shipped lidar-only model only with more
top-1 hits than the shipped model and at least as many top-10 hits. The held-out pair is scored once for the
selected candidate, reported whatever it gives; that figure decides nothing.
Outcome (``docs/results/real-tune``): the triplet's collapse did not recur for good: at both temperatures the
drives-apart margin first shrank (epochs 1-4: 3.6e-4 to 1.3e-2) and then grew back, to 0.088 and 0.107 at
temperature 0.3's epochs 5 and 6, the only candidates to pass the gate (shipped 0.173; temperature 0.1 reached
0.048 and 0.036), with the mean loss
falling below log 7 from epoch 2 (1.32 at epoch 6, still falling). Both stable (ratios 0.031, 0.034). On the
re-rendered validation 8 / 25 and 10 / 24 top-1 / top-10 hits, against the shipped model's 11 / 32 in the same
run: epoch 6 selected, not shipped. The held-out pair, scored once for it: AR@1 / AR@5 / AR@10 16.7 / 25.0 / 25.0
at 9 m (shipped 16.7 / 66.7 / 75.0), verified AR@1 25.0 (shipped 100).

RULE, round 10 (written 2026-12-24 17:24 UTC, after round 9's validation figures were seen and before its
held-out score or any of this round's candidates was trained or scored): InfoNCE as round 9, two runs: temperature
0.3 continued to 12 epochs (``tune --epochs 12`` resumes ``runs/real-tune-nce30``; its distances were still
growing and its loss falling), and temperature 1.0 from the shipped weights (``runs/real-tune-nce100``, 6
epochs; a larger temperature's optimum lies at a larger scale, so it should shrink the shipped embedding less).
Candidates: epoch files 8, 10 and 12 of the first and 2, 4 and 6 of the second, with 24 draws. Gate, stability,
selection (ties: more top-10 hits, then the earlier epoch, then temperature 1.0), replacement and the held-out
score as in round 9, with ``select-rendered --out runs/real-tune-select-r10.json``.
Outcome (``docs/results/real-tune``): temperature 1.0 failed the gate at every epoch file (margins 8.0e-3, -0.015,
-1.0e-3: consecutive windows as far apart as other drives); temperature 0.3's epochs 8, 10 and 12 passed (0.110,
0.073, 0.096) and were stable (ratios 0.026, 0.032, 0.029), with 8 top-1 hits each and 30, 23 and 25 top-10 hits
(shipped 11 and 32 in the same run): epoch 8 selected, not shipped. The held-out pair, scored once for it: AR@1 /
AR@5 / AR@10 16.7 / 25.0 / 25.0 at 9 m, verified AR@1 16.7.

RULE, map views (written 2026-12-24 20:20 UTC, before ``views-heldout`` existed or any held-out window was read
by it): the candidate is the shipped lidar-only model unchanged, with each database window also described as
seen from a virtual vehicle 7 m to its left and one 7 m to its right, same heading (``rendered``, pick
"nearest", over the map of all that drive's keyframes without moving points); a place's distance to a query is
the smallest over its three descriptors. Evidence before this rule, from a scratch probe on the validation scenes
(19:51 UTC, the protocol that ``views`` now commits): against queries rendered 7 m left, 5 m left, 7 m right and
at the vehicle's own position, all turned 180 deg, top-1 of 38 went from 11, 15, 16, 20 as driven to 36, 34, 35,
26 with views; but queries and views come from one renderer, which favours the views, and a scan re-rendered at
its own pose loses half its top-1 hits against the real one (``fidelity``). The held-out pair is scored once
(``views-heldout``, the split, windows and radius of ``docs/results/real-nuscenes``) and reported whatever it
gives. Nothing ships on it: the product has no map views; a real gain would make them the next product step
(rendered at ingest, one place several descriptors), a loss would close the direction.
Outcome (``docs/results/real-views``): ``views`` re-measured the probe's figures exactly (11 / 15 / 16 / 20 top-1
of 38 as driven, 36 / 34 / 35 / 26 with views). ``views-heldout`` gave, as driven, the committed table's 16.7 /
66.7 / 75.0 at 9 m (so its split and windows are the eval's), and with views **0.0 / 16.7 / 41.7**: every one of
the 12 queries ranked its first right place lower. Rendered views sit nearer a real query than the real windows
of other places do, so they crowd the ranking; the direction is closed for this renderer. ``fidelity`` (same
day, validation only): re-rendered at its own pose, a scan keeps 20 of its 37 top-1 hits with the "nearest" rule
and 25 with "ray"; without its moving objects and out-of-range points, as recorded, it keeps 35.

RULE, planar poses (written 2026-12-24 23:02 UTC, before any held-out window was read under the new poses):
nuScenes localises in 2-D (its ego poses keep z = 0 on every road; the devkit's maintainers say so), but the poses
of ``real_nuscenes_lidar`` carry roll and pitch, up to 3.7 deg. Going up or down a slope tilted but at constant
height, two keyframes disagree on where the road is: as given, the next keyframe's road lies 0.09-0.15 m off this
one's on scenes 0006 and 1072 (median over the scene; 0.01 on the flatter 0001 and 0005) and about 0.9 m two
keyframes on, so the side frames of every window, and every map the renderer used, were smeared in height. The
loader now flattens such poses to position and heading (``LidarSequenceConfig.poses = "auto"``): 0.007-0.023 m.
The fidelity probe (validation only, shipped weights) moved from 37 / 35 / 20 / 25 top-1 of 38 (as recorded /
static / rendered nearest / ray) to 37 / 37 / 34 / 33. The change is chosen on that geometry alone and ships
whatever the held-out pair gives: it is a fix of the canonical frame, not a selection. The held-out pair is then
scored once with the shipped lidar-only weights (and Scan Context), by ``gspr eval run`` on the committed real
table's command with a fresh cache, and that table is replaced by the result whichever way it goes. No weights
change; the descriptor reference of ``tests/data/test_real_descriptor.py`` is recomputed if the new windows move it.
Amended 23:04 UTC, while that scoring ran and before its figures were printed or read: the fix moves from the
loader into the window. The shared reference check (``../shared/tools/real_revisit_check.py``) builds its windows
from the raw poses, so a loader-only fix would leave it and ``gspr eval`` disagreeing, and an uploaded window with
such poses would stay smeared. ``SensorWindow.frame_to_current`` now stands every frame's vehicle on the current
frame's road (the relative pose keeps its rotation and horizontal offset; its height offset is zero, which within
a window's few metres is what a road allows). Measured on the four training and validation scenes (consecutive
keyframes, both neighbours, median |dz| of road where both scanned it): as given 0.010-0.148 m, flattened in the
loader 0.012-0.037 m, stood on the road 0.007-0.013 m. It keeps the real relative attitude that flattening drops,
and the loader's default goes back to the poses as given (flattening stays an option, for maps). Candidate A (the
loader flattening, being scored) is reported as scored; candidate B (the window rule, loader as given) is then
scored once by the same command with a fresh cache, ships whatever it gives, and replaces the committed real
table. Scan Context reads only the current frame, so only the learned method can move.
As built, B differs from the amendment's wording in where the rule lives, not in what it does: it is
``SensorWindow.on_road``, applied by the lidar-only pipeline (``PipelineConfig.frames_on_road``) rather than inside
``frame_to_current`` for every preset, so that the camera presets' sim figures stay unchanged by construction; and
the loader keeps no pose option at all (the recipe's maps flatten their poses themselves, ``map_sensor_pose``).
Outcome (``docs/results/real-poses``): candidate A 16.7 / 58.3 / 83.3 at 9 m, verified 91.7; candidate B, shipped,
16.7 / 50.0 / 83.3, verified 100 (before: 16.7 / 66.7 / 75.0, verified 100). Under the final code the fidelity
probe keeps 36 / 37 / 32 / 32 of 38 (as recorded / static / rendered nearest / ray; ray-cast surfels 14).

RULE, map views over consistent maps (written 2026-12-24 23:25 UTC, after ``views`` had started under the new
maps and before it printed any figure, and before ``views-heldout`` read a held-out window under them): the
candidate of RULE, map views, unchanged (the shipped lidar-only weights, each database window also described from
virtual vehicles 7 m to either side, pick "nearest", over its drive's map; a place's distance the smallest of its
three), now over maps whose scans agree on the road (``map_sensor_pose``) and with the pipeline standing frames on
the road. Why again: the probe that closed the direction measured a renderer over smeared maps (20 of 37 top-1
hits kept at the vehicle's own pose); over consistent maps it keeps 32 of 36. The held-out pair is scored once by
``views-heldout`` and reported whatever it gives. Nothing ships on it: a gain over "as driven" in both AR@1 and
AR@10 at 9 m makes map views the next product step (rendered at ingest, several descriptors a place), anything
else closes the direction for good.
Outcome (``docs/results/real-poses``): validation (38 rendered queries turned 180 deg; 7 m left / 5 m left / 7 m
right / own position) 18 / 21 / 25 / 32 top-1 as driven, 38 / 37 / 37 / 35 with views. The held-out pair, scored
once: as driven 16.7 / 50.0 / 83.3 at 9 m (exactly the committed table, so split and windows are the eval's), with
views **8.3 / 33.3 / 50.0**; 9 of 12 queries ranked their first right place lower. Closed for good: a rendering
from a viewpoint the drive never took lacks what only that viewpoint sees, and validation queries rendered the
same way share the lack, so they cannot tell.

RULE, round 11 (written 2026-12-25 01:40 UTC, before its training cache was built and before any of its candidates
was trained or scored): rounds 6-10 trained on renderings of real scans, which lack what only the other viewpoint
sees. The simulator ray-casts each traversal from where it drives, so a reversed traversal on the other carriageway
sees what that viewpoint sees. Training data (``street-cache``, every window without boxes): three boulevard towns
(seeds ``STREET_TRAIN_SEEDS``, ``street_config``: the real-street options with every road a boulevard; four
traversals forward / reversed / forward / reversed with the units nuscenes, nuscenes, os128, kitti; 60 keyframes
each), whose reversed traversals revisit 6-9 m over, and the four real scenes as driven (0006 and 1072 only as the
trainer's per-epoch validation, which selects nothing). Two runs from the shipped weights under its own settings
(``tune``: 6 epochs of 150 tuples, hardest positive, yaw augmentation 180 deg, position noise 0.01 m, learning rate
3e-5, one thread each, side by side): ``runs/streets-triplet`` (lazy triplet, margin 0.5) and
``runs/streets-nce30`` (InfoNCE, temperature 0.3). Candidates: epoch files 3 and 6 of each with 24 draws
(``finish --draws 24``). Gates, in order: round 7's separation (margin > 0.05), then stability (ratio <= 0.1,
``stability``). Selection (``street-select``, the shipped model in the same run): the validation town (seed
``STREET_VAL_SEED``, never trained on; three traversals with the nuScenes unit, all in the lane by the median: the
forward one is the database, the two reversed ones the queries, 6-8 m over and turned about 180 deg; 9 m,
ground-truth positions), most top-1 hits (ties: more top-10 hits, then the earlier epoch, then the triplet run).
The selected candidate replaces the shipped lidar-only model only if it has more top-1 hits than the shipped model
there and at least as many top-10 hits, and on this recipe's real pseudo-revisit (``select``, validation scenes
0006 and 1072) keeps at least 36 of its 38 queries' top-10 hits (the shipped model has 38). The held-out pair is
then scored once for the selected candidate by the committed real table's command with a fresh cache and reported
whatever it gives; if the candidate replaced the shipped model, that result replaces the committed table.
Outcome (``docs/results/real-streets``): the triplet run collapsed (drives-apart margin 1.3e-3 and 6.1e-4 at
epochs 3 and 6, mean loss 0.501 at the margin 0.5); InfoNCE shrank then passed the gate at epoch 6 only (0.044,
then 0.059; stability ratio 0.035). On the validation town it found 48 top-1 / 83 top-10 hits of 84 against the
shipped model's 58 / 83: selected, not shipped. The held-out pair, scored once for it: 0.0 / 8.3 / 8.3 at 9 m,
verified 8.3 (shipped 16.7 / 50.0 / 83.3, verified 100). ``draw-gaps`` (same day, training windows only) then
compared what the loss sees with what is searched: see that README.

RULE, round 12 (written 2026-12-25 02:32 UTC, after round 11's figures and ``draw-gaps``' one-draw figures were
seen, before its 24-draw figure printed and before any of this round's candidates was trained or scored): every
round so far trained a descriptor of one pooling draw, and one draw of the shipped weights puts any two training
windows about 1.5 apart (squared; ``draw-gaps``), while inference searches the mean of 24 draws, each its own
voxel subset. This round trains what is searched, as far as a CPU allows: ``TrainConfig.train_draws`` = 4, each
draw its own random 2048 rows of the whole voxel sample. One run, ``runs/streets-nce30-d4``: round 11's InfoNCE run
otherwise unchanged (the same cache, temperature 0.3, hardest positive, yaw 180 deg, position noise 0.01 m,
learning rate 3e-5), 4 epochs of 120 tuples at two threads (``tune --train-draws 4 --tuples 120 --epochs 4
--threads 2``). Candidates: epoch files 2 and 4 with 24 draws. Gates, selection, replacement and the held-out
score exactly as in round 11, against the shipped model's 58 top-1 / 83 top-10 of 84 on the validation town
(``runs/streets-select.json``, the same run file).
Outcome (``docs/results/real-streets``): drives apart by 0.033 at epoch 2 (gated out) and 0.050 at epoch 4
(passed; stability ratio 0.031); on the validation town epoch 4 found 56 top-1 / 75 top-10 of 84 against the
shipped model's 58 / 83: selected, not shipped. The held-out pair, scored once for it: 0.0 / 0.0 / 0.0 at 9 m,
verified 8.3. ``draw-gaps``' 24-draw figure, printed after this rule was written: any two windows 1.48 apart too,
so averaging draws does not bring windows nearer; it misorders 32 % of the tuples against 38-42 % for one draw.

RULE, street centre (written 2026-12-25 04:44 UTC, after a scratch run of the same probe printed the figures it
then gave; no held-out window was read): the voxel grid and its sampling are centred on the ego, so a revisit
from the other carriageway, 6-11 m over, is cut into other cells about another centre. ``street-centre`` moves each
scene sideways before voxelisation so that its origin is a label-free guess at the street's centre line
(``STREET_CENTRES``), with the shipped weights, on the validation boulevard town and on the re-rendered real
validation. An origin becomes a candidate only if, on both, it gains top-1 hits over the ego origin and loses none
of its top-10 hits; the candidate with the most real top-1 hits would be scored once on the held-out pair by the
committed table's command and would ship (as a voxel setting of the lidar-only model) only if it beat the shipped
row there. No origin qualifies, so the held-out pair is not read.
Outcome (``docs/results/real-streets/street-centre.json``, the same figures as the scratch run): the wall midpoint at
the median brings a reversed sim query's origin within 0.6 m, across the street, of its nearest database window's
(median; ego 6.7 m) and gains 5 of 84 sim top-1 hits, but no real one (18 of 38 either way) and loses a real
top-10 hit (35 against 36). The cloud mean gains one sim top-1 hit and loses one real; the walls' 5 % quantile
gains one sim hit and loses three real top-1 and four top-10. None qualifies; the held-out pair was not read.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gspr.data.collection import unannotated  # noqa: E402
from gspr.data.loaders.calibration import read_extrinsic  # noqa: E402
from gspr.data.loaders.lidar_sequence import LidarSequence  # noqa: E402
from gspr.data.semantics import Label  # noqa: E402
from gspr.data.window import Frame, SensorWindow  # noqa: E402
from gspr.eval.stability import jitter_stability  # noqa: E402
from gspr.gdg.cache import SceneCache  # noqa: E402
from gspr.gdg.identity import fingerprint  # noqa: E402
from gspr.gdg.loss import DEFAULT_MARGIN, DEFAULT_TEMPERATURE, LOSSES  # noqa: E402
from gspr.gdg.voxelize import voxelize  # noqa: E402
from gspr.pipeline import Pipeline, build_scene  # noqa: E402

SHARED = REPO.parent / "shared" / "data"
REAL = SHARED / "real_nuscenes_lidar"
EXTRINSIC = SHARED / "nuscenes_mini_frame" / "frame.json"
TRAIN_SCENES = ("scene-0001", "scene-0005")
VAL_SCENES = ("scene-0006", "scene-1072")
LATERAL_M = 7.0
#: the validation traversals of this recipe's caches (``cache`` and ``tune-cache`` name them real/<scene>)
REAL_VAL_TRAVERSALS = tuple(f"real/{s}" for s in VAL_SCENES)
#: the held-out test's database drives (its queries are scene 0004): read only by ``views-heldout``
HELDOUT_DB = ("scene-0002", "scene-0001", "scene-0005", "scene-0006", "scene-1072")


def sequence(scene: str) -> LidarSequence:
    return LidarSequence(REAL / scene, read_extrinsic(EXTRINSIC))


def moved(window: SensorWindow, lateral_m: float, yaw_deg: float) -> SensorWindow:
    """The same returns seen from a virtual ego ``lateral_m`` to the left, turned by ``yaw_deg``: every frame's
    ego frame is re-expressed, so the aggregation, near cut (sensor frame) and box erasing are unchanged."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    virtual_in_ego = np.array([[c, -s, 0, 0], [s, c, 0, lateral_m], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    M = np.linalg.inv(virtual_in_ego)  # ego -> virtual ego
    frames = [Frame(f.timestamp, f.lidar, M @ f.lidar_to_ego, f.ego_pose @ virtual_in_ego, f.cameras,
                    f.boxes.transformed(M)) for f in window.frames]
    return SensorWindow(frames, window.current, window.pose_kind, window.window_id, dict(window.meta))


def scene_windows(scene: str, parity: int | None = None):
    seq = sequence(scene)
    centres = [c for c in range(1, len(seq) - 1) if parity is None or c % 2 == parity]
    return list(seq.windows(3, centres))


#: eval-time pooling draws of the shipped model; training validates with one (8x cheaper), ``finish`` sets them
POOL_DRAWS = 8
#: round 4's draws under the cell order (each draw its own voxel subset)
CELL_DRAWS = 24


def model_config(pool_draws: int = POOL_DRAWS):
    """The shipped lidar-only network with the stable sampling (gspr.gdg.sampling)."""
    from gspr.gdg.config import preset

    base = preset("fast-cpu")
    return dataclasses.replace(base, pool_order="spatial", pool_draws=pool_draws,
                               voxel=dataclasses.replace(base.voxel, sampling="spatial"))


#: round 2's candidates: fixed voxel grid edges for the cell sampling, metres (and degrees of azimuth)
CELL_EDGES = (0.9, 1.0)


def cell_config(base, edge: float, pool_draws: int = CELL_DRAWS):
    """``base`` (the shipped model's configuration, clouds centred in x, y) with the cell sampling and pooling on
    one fixed grid of edge ``edge``. Rounds 2-4 started from :func:`model_config` instead, which leaves
    ``centre_xy`` off: their candidates were ego-centred."""
    from gspr.gdg.config import cell_settings

    return cell_settings(dataclasses.replace(base, pool_draws=pool_draws), edge)


def cmd_cells(args) -> None:
    """Round 2's candidates: the shipped weights under the cell sampling, one file per grid edge."""
    from gspr.gdg.checkpoint import save_model
    from gspr.gdg.model import GDGModel

    shipped = Pipeline.load(args.preset, args.model).model
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for edge in CELL_EDGES:
        model = GDGModel(cell_config(shipped.config, edge))
        model.load_state_dict(shipped.state_dict())
        path = out / f"model-cell{edge:.1f}.pt"
        save_model(path, model, meta={**shipped.meta, "inference": {"sampling": "cell", "edge": edge}})
        print("wrote", path, flush=True)


def cmd_ship(args) -> None:
    """Write the selected candidate as the shipped model, with its validation and stability figures in its meta."""
    from gspr.gdg.checkpoint import load_model, save_model

    model = load_model(args.candidate)
    name = Path(args.candidate).stem
    select = json.loads(Path(args.select).read_text())[name]
    stability = json.loads(Path(args.stability).read_text())[name]
    c = model.config
    inference = {"pool_order": c.pool_order, "voxel.sampling": c.voxel.sampling, "voxel.adaptive": c.voxel.adaptive,
                 "voxel.initial_size": c.voxel.initial_size, "voxel.sample_size": c.voxel.sample_size,
                 "pool_draws": c.pool_draws, "centre_xy": c.centre_xy, "pipeline": "lidar-only without dome"}
    meta = {k: v for k, v in model.meta.items() if k != "inference"}
    meta["real_lidar"] = {"selected_by": f"recipes/real_lidar.py RULE, {args.round}", "candidate": name,
                          "validation": select, "stability_scene_0001": stability, "inference": inference}
    save_model(args.out, model, meta=meta)
    print("wrote", args.out, flush=True)


def cmd_finish(args) -> None:
    """Every epoch file of a run with the eval-time pooling draws set (``model-epN-d<draws>.pt`` beside it)."""
    from gspr.gdg.checkpoint import load_model, save_model

    for path in sorted(Path(args.run).glob("model-ep*.pt")):
        if "-d" in path.stem:
            continue
        out = path.with_name(f"{path.stem}-d{args.draws}.pt")
        if not out.is_file():
            model = load_model(path)
            meta = {**model.meta, "inference": {"pool_draws": args.draws, "was": model.config.pool_draws}}
            save_model(out, model.with_settings(pool_draws=args.draws), meta=meta)
            print("wrote", out, flush=True)


#: the simulated towns mixed into training: every LiDAR unit, kerbs, boulevards with medians, gentle slopes
SIM_SEEDS = (21, 22, 23)


def sim_config(seed: int):
    from gspr.sim.config import RigConfig, SimConfig, TOWN_PRESETS, TraversalConfig

    town = TOWN_PRESETS["small"]
    town = dataclasses.replace(town, roads=dataclasses.replace(town.roads, kerb_height=0.12, boulevard_fraction=0.5,
                                                               slope_grade=0.03))
    traversal = TraversalConfig(conditions=("day_clear",), reversed=(False, True, False, True),
                                lidar_models=("nuscenes", "kitti", "os128", "nuscenes"))
    # the lidar-only model sees no image: the smallest cameras keep the simulator's time on the LiDAR
    return SimConfig(seed=seed, traversals=4, frames=60, town=town, traversal=traversal,
                     rig=RigConfig(width=64, height=36))


#: round 11's towns: every road a boulevard (a median, two lanes each way), so that reversed traversals revisit
#: from the other carriageway 6-9 m over, as scene 0004 revisits scene 0002; training and validation
STREET_TRAIN_SEEDS = (31, 32, 33)
STREET_VAL_SEED = 34


def street_config(seed: int, validation: bool = False):
    """A town of round 11: the real-street options with every road a boulevard. Training towns drive four
    traversals (forward, reversed, forward, reversed) with the sensor mix weighted to nuScenes' unit; the
    validation town drives one forward (the database) and two reversed (the queries), all with the nuScenes
    unit: the held-out pair's shape."""
    from gspr.sim.config import RigConfig, SimConfig, TOWN_PRESETS, TraversalConfig, with_real_streets

    town = with_real_streets(TOWN_PRESETS["small"])
    town = dataclasses.replace(town, roads=dataclasses.replace(town.roads, boulevard_fraction=1.0))
    units = ("nuscenes",) * 3 if validation else ("nuscenes", "nuscenes", "os128", "kitti")
    reverse = (False, True, True) if validation else (False, True, False, True)
    # validation keeps every traversal in the lane by the median: each query then has its place 6-8 m over
    lanes = (1.0,) if validation else TraversalConfig.ego_lane_weights
    traversal = TraversalConfig(conditions=("day_clear",), reversed=reverse, lidar_models=units, ego_lane_weights=lanes)
    return SimConfig(seed=seed, traversals=len(units), frames=50 if validation else 60, town=town,
                     traversal=traversal, rig=RigConfig(width=64, height=36))


def street_dataset(seed: int, root: Path, validation: bool = False):
    """Round 11's town ``seed`` under ``root`` (simulated once; a town is deterministic in its seed)."""
    from gspr.data.dataset import Dataset
    from gspr.sim.generate import generate

    out = root / f"streets-s{seed}"
    if not (out / "dataset.json").is_file():
        generate(street_config(seed, validation), out, progress=False, overwrite=True)
    return Dataset(out)


def street_windows(ds, traversal: str):
    """(windows without boxes, as a vehicle uploads them; their ground-truth x, y) of a traversal of a town."""
    from gspr.data.collection import without_boxes

    windows = [without_boxes(w) for w in ds.windows(traversal, 3)]
    records = ds.traversals[traversal].records
    return windows, np.array([records[int(w.meta["frame"])].gt_pose[:2, 3] for w in windows])


def cmd_street_cache(args) -> None:
    """Round 11's training cache, under the shipped model's settings: every keyframe window of the four real
    scenes as driven (traversal ``real/<scene>``) and every window of the training boulevard towns (traversal
    ``sim-seed<seed>/<traversal>``, position = ground truth), all without boxes."""
    from gspr.data.collection import without_boxes

    cache, put = shipped_cache(args)
    for scene in TRAIN_SCENES + VAL_SCENES:
        for w in scene_windows(scene):
            put(w.window_id.replace("/", "."), without_boxes(w), w.pose[:2, 3], f"real/{scene}")
        print(scene, "cached", len(cache), flush=True)
    for seed in STREET_TRAIN_SEEDS:
        ds = street_dataset(seed, Path(args.data))
        for t in ds.traversals:
            windows, xy = street_windows(ds, t)
            for w, p in zip(windows, xy):
                put(w.window_id.replace("/", "."), w, p, f"{ds.name}/{t}")
        print(ds.name, "cached", len(cache), flush=True)


def cmd_street_select(args) -> None:
    """Round 11's selection figures: each candidate (and the shipped model) on the validation boulevard town,
    its two reversed traversals' windows against the forward one's, top-1 and top-10 hits at 9 m (ground-truth
    positions; windows without boxes); voxel rows computed once."""
    ds = street_dataset(STREET_VAL_SEED, Path(args.data), validation=True)
    db, db_xy = street_windows(ds, "traversal_00")
    q = [street_windows(ds, t) for t in ("traversal_01", "traversal_02")]
    queries, q_xy = [w for ws, _ in q for w in ws], np.concatenate([xy for _, xy in q])
    score_candidates(args.preset, gated_candidates(args), queries, db, args.out, q_xy, db_xy)


#: the street-centre probe's origins (``street-centre``): the ego (as shipped), the cloud's mean, and the midpoint
#: between the nearest structure left and right at two quantiles of its lateral distance (band along x, quantile)
STREET_CENTRES: dict[str, tuple[float, int] | str | None] = {
    "ego": None, "cloud mean": "mean", "walls q50 within 20 m": (20.0, 50), "walls q5 within 20 m": (20.0, 5)}


def street_centre_y(means: np.ndarray, how) -> float:
    """A label-free guess at the lateral offset of the street's centre line in the ego frame, which both
    carriageways of a reversed revisit share: the midpoint between the structure (Gaussians 0.5-4 m high, beyond
    1 m sideways, within ``band`` m along) left and right at a quantile of its lateral distance; 0 when either side
    shows fewer than 20 of them."""
    if how is None:
        return 0.0
    if how == "mean":
        return float(means[:, 1].mean())
    band, quantile = how
    near = (np.abs(means[:, 0]) < band) & (means[:, 2] > 0.5) & (means[:, 2] < 4.0) & (np.abs(means[:, 1]) < 40.0)
    y = means[near, 1]
    left, right = y[y > 1.0], -y[y < -1.0]
    if left.size < 20 or right.size < 20:
        return 0.0
    return 0.5 * float(np.percentile(left, quantile) - np.percentile(right, quantile))


def across_street_gaps(queries, db, radius_m: float = 9.0) -> list[float]:
    """Per query (pose, centre offset, true x, y) with a database place within ``radius_m``: how far its moved
    origin lies, across the street, from the nearest moved origin of the database's (pose, offset, x, y)."""
    def origin(pose: np.ndarray, c: float) -> np.ndarray:
        return (pose @ np.array([0.0, c, 0.0, 1.0]))[:2]

    db_xy = np.array([xy for _, _, xy in db])
    db_origin = np.array([origin(p, c) for p, c, _ in db])
    gaps = []
    for pose, c, xy in queries:
        if np.linalg.norm(db_xy - xy, axis=1).min() <= radius_m:
            o = origin(pose, c)
            j = int(np.argmin(np.linalg.norm(db_origin - o, axis=1)))
            gaps.append(abs(float((db[j][0][:2, :2].T @ (o - db_origin[j]))[1])))
    return gaps


def cmd_street_centre(args) -> None:
    """Probe (RULE, street centre): the shipped model with each scene moved sideways, before voxelisation, so that
    its origin is the street-centre guess of each entry of ``STREET_CENTRES``; on the validation boulevard town
    (also how far apart the reversed queries' origins and their database windows' then lie, across the street)
    and on the re-rendered real validation. Windows without boxes (the town's by ``street_windows``, the real ones
    by ``rendered_validation``); scenes built once."""
    pipe = Pipeline.load(args.preset, args.model)
    ds = street_dataset(STREET_VAL_SEED, Path(args.data), validation=True)
    town = {t: street_windows(ds, t) for t in ("traversal_00", "traversal_01", "traversal_02")}
    gt = {t: [ds.traversals[t].records[int(w.meta["frame"])].gt_pose for w in ws] for t, (ws, _) in town.items()}
    db, queries = rendered_validation()
    sets = {"sim": ([w for t in ("traversal_01", "traversal_02") for w in town[t][0]], town["traversal_00"][0]),
            "real": (queries, db)}
    xy = {"sim": (np.concatenate([town["traversal_01"][1], town["traversal_02"][1]]), town["traversal_00"][1]),
          "real": (np.array([w.pose[:2, 3] for w in queries]), np.array([w.pose[:2, 3] for w in db]))}
    scenes = {k: tuple([build_scene(w, pipe.config).scene for w in ws] for ws in pair) for k, pair in sets.items()}
    vc, rows_in = pipe.model.config.voxel, pipe.model.config.input_rows
    out = Path(args.out)
    results = json.loads(out.read_text()) if out.is_file() else {}
    results.update({"model": str(args.model or f"shipped {args.preset}"), "machine": args.machine,
                    "data": {"sim": f"validation boulevard town seed {STREET_VAL_SEED}: traversal_01 + 02 (reversed) "
                                    "against traversal_00, ground-truth positions",
                             "real": "re-rendered validation (queries: scenes 0006, 1072 rendered 7 m over, turned "
                                     "180 deg; database: four scenes as driven); no held-out scene"}})
    q_poses = [p for t in ("traversal_01", "traversal_02") for p in gt[t]]
    for name, how in STREET_CENTRES.items():
        if name in results:
            continue
        offsets = {k: tuple([street_centre_y(s.means, how) for s in sc] for sc in pair) for k, pair in scenes.items()}
        gaps = across_street_gaps(list(zip(q_poses, offsets["sim"][0], xy["sim"][0])),
                                  list(zip(gt["traversal_00"], offsets["sim"][1], xy["sim"][1])))
        entry = {"sim_across_street_gap_m": {"median": round(float(np.median(gaps)), 2),
                                             "p90": round(float(np.percentile(gaps, 90)), 2)}}
        for k, (q_scenes, db_scenes) in scenes.items():
            desc = [describe_rows(pipe, np.stack([voxelize(dataclasses.replace(
                        s, means=s.means - np.array([0.0, c, 0.0], np.float32)), vc).rows[:rows_in]
                        for s, c in zip(sc, cs)])) for sc, cs in zip((q_scenes, db_scenes), offsets[k])]
            entry[k] = summary(first_hits(desc[0], xy[k][0], desc[1], xy[k][1], 9.0))
        results[name] = entry
        print(name, entry, flush=True)
        out.write_text(json.dumps(results, indent=1) + "\n")


def cmd_sim(args) -> None:
    """Simulate the training towns and add their voxel rows to the cache (one dataset per town)."""
    from gspr.data.dataset import Dataset
    from gspr.sim.generate import generate

    config = Pipeline.load(args.preset).config
    vc = model_config().voxel
    cache = SceneCache.create(args.cache)
    cache.claim(dataclasses.replace(config.record(3), voxel_sha256=fingerprint(vc)))
    for seed in SIM_SEEDS:
        out = Path(args.data) / f"sim-s{seed}"
        if not (out / "dataset.json").is_file():
            generate(sim_config(seed), out, progress=False, overwrite=True)
        ds = Dataset(out)
        for t in ds.traversals:
            for w in ds.windows(t, 3):
                key = w.window_id.replace("/", ".")
                if key not in cache:
                    rows = voxelize(build_scene(w, config).scene, vc).rows
                    xy = ds.traversals[t].records[int(w.meta["frame"])].gt_pose[:2, 3]
                    cache.put(key, rows, tuple(xy), f"{ds.name}/{t}")
        print(out, "cached", flush=True)


def cmd_cache(args) -> None:
    config = Pipeline.load(args.preset).config
    vc = model_config().voxel
    cache = SceneCache.create(args.out)
    cache.claim(dataclasses.replace(config.record(3), voxel_sha256=fingerprint(vc)))
    for scene in TRAIN_SCENES + VAL_SCENES:
        for w in scene_windows(scene):
            key = w.window_id.replace("/", ".")
            if key in cache:
                continue
            rows = voxelize(build_scene(w, config).scene, vc).rows
            cache.put(key, rows, tuple(w.pose[:2, 3]), f"real/{scene}")
        print(scene, "cached", flush=True)


def cmd_train(args) -> None:
    """Fine-tune the shipped lidar-only weights on the training scenes (any heading), an epoch file each epoch."""
    from gspr.gdg.train import TrainConfig, Trainer

    config = TrainConfig(preset="fast-cpu", epochs=args.epochs, learning_rate=3e-5, positive="best",
                         augment_yaw_deg=180.0, position_noise_m=args.position_noise, tuples_per_epoch=100,
                         keep_epoch_models=True, threads=1,
                         val_traversals=REAL_VAL_TRAVERSALS, progress=False, seed=0)
    trainer = Trainer(SceneCache.open(args.cache), args.out, config, model_config(pool_draws=1))
    if not trainer.resume():
        trainer.model.load_state_dict(Pipeline.load(args.preset).model.state_dict())
    result = trainer.run()
    print(result, flush=True)


def describe_all(pipe: Pipeline, windows) -> np.ndarray:
    return np.stack([pipe.describe(w).descriptor for w in windows])


def first_hits(q_desc, q_xy, db_desc, db_xy, radius_m: float, views=()) -> list[int]:
    """Per findable query, the rank of its first database hit within ``radius_m``; with ``views`` (map views: one
    (n, d) array per view, row for row with ``db_desc``), a place's distance is the smallest over its own
    descriptor and its views'."""
    ranks = []
    for d, xy in zip(q_desc, q_xy):
        dist = np.linalg.norm(db_xy - xy, axis=1)
        if dist.min() > radius_m:
            continue
        place = np.min([((v - d) ** 2).sum(axis=1) for v in [db_desc, *views]], axis=0)
        order = np.argsort(place, kind="stable")
        ranks.append(int(next(i for i, j in enumerate(order) if dist[j] <= radius_m)))
    return ranks


def summary(ranks: list[int]) -> dict:
    r = np.array(ranks)
    return {"queries": len(r), **{f"ar@{n}": round(100 * float(np.mean(r < n)), 1) for n in (1, 5, 10)},
            "top1": int(np.sum(r < 1)), "top10": int(np.sum(r < 10))}


def scene_rows(pipe: Pipeline, windows, memo: dict) -> np.ndarray:
    """Voxel rows of each window under ``pipe``'s scenes and its model's voxel settings, computed once per
    setting (candidates that share them only run their network)."""
    from gspr.gdg.voxelize import voxelize

    key = (fingerprint(pipe.config), fingerprint(pipe.model.config.voxel), id(windows))
    if key not in memo:
        memo[key] = np.stack([voxelize(build_scene(w, pipe.config).scene, pipe.model.config.voxel).rows
                              for w in windows])
    return memo[key][:, : pipe.model.config.input_rows]


def describe_rows(pipe: Pipeline, rows: np.ndarray) -> np.ndarray:
    return np.concatenate([pipe.model.describe(rows[i:i + 8]) for i in range(0, len(rows), 8)])


def candidate_files(run: str | None, draws: int = POOL_DRAWS) -> list[Path]:
    """A run's candidates in epoch order: the ``-d<draws>`` files ``finish`` wrote, or epoch files made with the
    draws."""
    if run is None:
        return []
    if not list(Path(run).glob("model-ep*.pt")):  # round 2's settings files, in name order
        return sorted(Path(run).glob("model-*.pt"))
    files = sorted(Path(run).glob("model-ep*.pt"), key=lambda p: int(p.stem.split("ep")[1].split("-")[0]))
    finished = [p for p in files if p.stem.endswith(f"-d{draws}")]
    return finished or [p for p in files if "-d" not in p.stem]


def cmd_select(args) -> None:
    db = [w for s in TRAIN_SCENES + VAL_SCENES for w in scene_windows(s, parity=0)]
    queries = [moved(w, LATERAL_M, 180.0) for s in VAL_SCENES for w in scene_windows(s, parity=1)]
    models = candidate_files(args.run) + [Path(m) for m in args.candidate]
    candidates = [("shipped", None)] * (not args.skip_shipped) + [(p.stem, p) for p in models]
    score_candidates(args.preset, candidates, queries, db, args.out)


def each_candidate(preset: str, candidates, out: str | None, measure) -> None:
    """``measure(pipe)`` (a JSON-able dict) of each (name, model file or None for the shipped one), resuming from
    and written to the JSON ``out`` after each, so that a killed run keeps what it measured."""
    results = json.loads(Path(out).read_text()) if out and Path(out).is_file() else {}
    for name, path in candidates:
        if name in results:
            continue
        results[name] = measure(Pipeline.load(preset, path))
        print(name, results[name], flush=True)
        if out:
            Path(out).write_text(json.dumps(results, indent=1) + "\n")


def score_candidates(preset: str, candidates, queries, db, out: str | None, q_xy=None, db_xy=None) -> None:
    """Top-1 and top-10 hits at 9 m of each candidate on ``queries`` against ``db`` (:func:`each_candidate`), at
    the windows' own positions unless ``q_xy`` and ``db_xy`` say where they truly are; voxel rows computed once
    per setting."""
    memo: dict = {}
    if q_xy is None:
        q_xy, db_xy = np.array([w.pose[:2, 3] for w in queries]), np.array([w.pose[:2, 3] for w in db])

    def hits(pipe: Pipeline) -> dict:
        dq = describe_rows(pipe, scene_rows(pipe, queries, memo))
        dd = describe_rows(pipe, scene_rows(pipe, db, memo))
        return summary(first_hits(dq, q_xy, dd, db_xy, 9.0))

    each_candidate(preset, candidates, out, hits)


def cmd_stability(args) -> None:
    """1 cm of jitter against the next keyframe on scene 0001 (the protocol of shared/tools/stability_check.py)."""
    seq = sequence("scene-0001")
    models = [Path(args.model)] if args.model else candidate_files(args.run, args.draws)

    def stability(pipe: Pipeline) -> dict:
        r = jitter_stability(lambda w: pipe.describe(w).descriptor, lambda i: unannotated(seq.load_frame(i)))
        return {"jitter": r.jitter_median, "next": r.next_median, "ratio": r.ratio}

    each_candidate(args.preset, [(p.stem, p) for p in models], args.out, stability)


#: the re-rendered pseudo-revisit: a virtual HDL-32E (nuScenes' beam table, 1084 steps a turn) and its near cut
RENDER_BEAMS_DEG = tuple(float(a) for a in np.linspace(-30.67, 10.67, 32))
RENDER_AZIMUTH_STEPS = 1084
RENDER_RANGE_M = (2.5, 80.0)


def static_points(seq: LidarSequence, i: int, points: np.ndarray) -> np.ndarray:
    """(N,) bool: the points of scan ``i`` a map keeps, neither labelled moving nor in the near field (the ego's
    own body)."""
    keep = np.linalg.norm(points[:, :3], axis=1) > RENDER_RANGE_M[0]
    moving = seq.moving_points(i)
    return keep if moving is None else keep & ~moving


def flattened(pose: np.ndarray) -> np.ndarray:
    """The pose without its roll and pitch: position and heading (the x axis's direction on the ground) kept."""
    yaw = np.arctan2(pose[1, 0], pose[0, 0])
    out = np.eye(4)
    out[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    out[:3, 3] = pose[:3, 3]
    return out


def map_sensor_pose(seq: LidarSequence, i: int) -> np.ndarray:
    """Scan i's sensor -> world for a map of the drive: its ego pose flattened (RULE, planar poses: nuScenes'
    poses climb a slope tilted at constant height, so unflattened scans disagree on the road by up to 0.9 m two
    keyframes apart), so that each scan's own road is the world's z = 0 under it."""
    return flattened(seq.ego_pose(i)) @ seq.lidar_to_ego


def static_map(scene: str, parity: int) -> np.ndarray:
    """(N, 4) world xyz and intensity of one parity's keyframes of a drive (:func:`map_sensor_pose`), without the
    points labelled moving and the near field (the ego's own body)."""
    seq = sequence(scene)
    out = []
    for i in range(parity, len(seq), 2):
        pts = seq.read_points(i)[:, :4].astype(np.float64)
        keep = static_points(seq, i, pts)
        P = map_sensor_pose(seq, i)
        out.append(np.concatenate([pts[keep, :3] @ P[:3, :3].T + P[:3, 3], pts[keep, 3:4]], axis=1))
    return np.concatenate(out)


#: how a rendered pixel picks its return among the map points inside it: "nearest" (rounds 6-10: the smallest
#: range) or "ray" (of the points on the front surface, within RAY_FRONT of the smallest range, the one nearest
#: the beam's centre line, as a real beam's return lies on its cone)
PICKS = ("nearest", "ray")
RAY_FRONT = 0.1
#: a surfel's half-width bounds (m): the gap to its neighbours, never a point and never a wall
SURFEL_HALF_M = (0.03, 0.6)


def rendered_frame(world: np.ndarray, sensor_pose: np.ndarray, pick: str = "nearest") -> np.ndarray:
    """(M, 4) float32 sensor-frame returns of a virtual spinning LiDAR at ``sensor_pose`` (sensor -> world) over a
    point map: each map point falls in its nearest beam and azimuth step, and each (beam, step) returns one of its
    points (``pick``), the nearest or one on the front surface, so what is hidden from the new viewpoint is
    dropped."""
    near = np.linalg.norm(world[:, :2] - sensor_pose[:2, 3], axis=1) < RENDER_RANGE_M[1]
    inv = np.linalg.inv(sensor_pose)
    local = world[near, :3] @ inv[:3, :3].T + inv[:3, 3]
    r = np.linalg.norm(local, axis=1)
    ok = (r > RENDER_RANGE_M[0]) & (r < RENDER_RANGE_M[1])
    local, rest, r = local[ok], world[near][ok, 3:], r[ok]
    beams = np.asarray(RENDER_BEAMS_DEG)
    elevation = np.degrees(np.arcsin(local[:, 2] / r))
    ring = np.clip(np.searchsorted(beams, elevation), 1, len(beams) - 1)
    ring -= (elevation - beams[ring - 1]) < (beams[ring] - elevation)
    inside = np.abs(elevation - beams[ring]) <= (beams[1] - beams[0]) / 2
    turn = (np.arctan2(local[:, 1], local[:, 0]) + np.pi) / (2 * np.pi) * RENDER_AZIMUTH_STEPS
    step = np.minimum(turn.astype(np.int64), RENDER_AZIMUTH_STEPS - 1)
    pixel = np.where(inside, ring * RENDER_AZIMUTH_STEPS + step, -1)
    if pick == "ray":
        nearest = np.full(len(beams) * RENDER_AZIMUTH_STEPS, np.inf)
        np.minimum.at(nearest, pixel[inside], r[inside])
        pixel = np.where(inside & (r <= nearest[np.maximum(pixel, 0)] * (1 + RAY_FRONT)), pixel, -1)
        azimuth_off = (turn - step - 0.5) * 360.0 / RENDER_AZIMUTH_STEPS
        key = (elevation - beams[ring]) ** 2 + azimuth_off ** 2
    elif pick == "nearest":
        key = r
    else:
        raise ValueError(f"pick: one of {PICKS}, got {pick!r}")
    order = np.lexsort((key, pixel))
    pixel = pixel[order]
    first = np.flatnonzero((pixel >= 0) & np.r_[True, pixel[1:] != pixel[:-1]])
    keep = order[first]
    return np.concatenate([local[keep], rest[keep]], axis=1).astype(np.float32)


class SurfelMap:
    """A point map as surfaces for a ray-casting LiDAR: each map point becomes a square surfel about its normal
    (Open3D's estimate from its 16 neighbours), as wide as the distance to its ``neighbours``-th neighbour
    (clipped to SURFEL_HALF_M), and Open3D's RaycastingScene finds where each beam of a virtual HDL-32E first
    meets one. Unlike :func:`rendered_frame`, which returns one of the map points in a pixel, a return lies on
    its beam's ray, as a real one does, and on the surface that the beam meets first."""

    def __init__(self, world: np.ndarray, neighbours: int = 4):
        import open3d as o3d
        from scipy.spatial import cKDTree

        xyz = world[:, :3].astype(np.float64)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(16))
        normal = np.asarray(cloud.normals)
        half = np.clip(cKDTree(xyz).query(xyz, k=neighbours + 1, workers=2)[0][:, -1], *SURFEL_HALF_M)
        helper = np.where(np.abs(normal[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
        u = np.cross(normal, helper)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        v = np.cross(normal, u)
        corners = np.stack([xyz + half[:, None] * (a * u + b * v) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))], 1)
        first = 4 * np.arange(len(xyz))[:, None]
        triangles = np.concatenate([first + [0, 1, 2], first + [0, 2, 3]]).astype(np.uint32)
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(corners.reshape(-1, 3).astype(np.float32)),
                                 o3d.core.Tensor(triangles))
        self.rest = world[:, 3:]
        elevation = np.radians(np.asarray(RENDER_BEAMS_DEG))[:, None]
        azimuth = ((np.arange(RENDER_AZIMUTH_STEPS) + 0.5) / RENDER_AZIMUTH_STEPS * 2 - 1)[None, :] * np.pi
        rays = np.broadcast_arrays(np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                   np.sin(elevation))
        self.beams = np.stack(rays, -1).reshape(-1, 3)

    def frame(self, sensor_pose: np.ndarray) -> np.ndarray:
        """(M, 4) float32 sensor-frame returns at ``sensor_pose`` (sensor -> world); each ray starts at the near
        cut, so the map's points there (other frames' ego bodies) hide nothing."""
        import open3d as o3d

        near, far = RENDER_RANGE_M
        ray = self.beams @ sensor_pose[:3, :3].T
        hit = self.scene.cast_rays(o3d.core.Tensor(np.concatenate([sensor_pose[:3, 3] + near * ray, ray], 1)
                                                   .astype(np.float32)))
        t = hit["t_hit"].numpy() + near
        ok = np.isfinite(t) & (t < far)
        point = hit["primitive_ids"].numpy()[ok].astype(np.int64) % len(self.rest)  # two triangles a point
        return np.concatenate([self.beams[ok] * t[ok, None], self.rest[point]], axis=1).astype(np.float32)


def rendered(window: SensorWindow, world: np.ndarray | SurfelMap, lateral_m: float, yaw_deg: float,
             along_m: float = 0.0, pick: str = "nearest") -> SensorWindow:
    """The window as a virtual vehicle ``lateral_m`` to the left (and ``along_m`` ahead), turned by ``yaw_deg``,
    would have scanned the map ``world`` (points, rendered by ``pick``, or a :class:`SurfelMap`): every frame
    rendered anew from its moved sensor pose (unlike :func:`moved`, which keeps the returns and only re-expresses
    them), without boxes."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    virtual_in_ego = np.array([[c, -s, 0, along_m], [s, c, 0, lateral_m], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    frames = []
    for f in window.frames:
        pose = flattened(f.ego_pose) @ virtual_in_ego  # as the map is (map_sensor_pose)
        sensor = pose @ f.lidar_to_ego
        scan = world.frame(sensor) if isinstance(world, SurfelMap) else rendered_frame(world, sensor, pick)
        frames.append(Frame(f.timestamp, scan, f.lidar_to_ego.copy(), pose))
    return SensorWindow(frames, window.current, window.pose_kind, window.window_id, dict(window.meta))


def validation_database(scene: str) -> list[SensorWindow]:
    """A scene's part of the rendered protocols' database: its even keyframes as driven, without boxes."""
    from gspr.data.collection import without_boxes

    return [without_boxes(w) for w in scene_windows(scene, parity=0)]


def rendered_validation() -> tuple[list[SensorWindow], list[SensorWindow]]:
    """The re-rendered pseudo-revisit: the database (:func:`validation_database` of the four scenes) and the
    queries (the validation scenes' odd keyframes rendered 7 m over and turned 180 deg from the map of their odd
    keyframes)."""
    db = [w for s in TRAIN_SCENES + VAL_SCENES for w in validation_database(s)]
    queries = []
    for s in VAL_SCENES:
        world = static_map(s, parity=1)
        queries += [rendered(w, world, LATERAL_M, 180.0) for w in scene_windows(s, parity=1)]
    return db, queries


def cmd_rendered(args) -> None:
    """The shipped model (or ``--model``) on RULE's pseudo-revisit and on the re-rendered one: the same database
    (even keyframes of the four scenes, as driven), queries at the validation scenes' odd keyframes moved 7 m and
    turned 180 deg, once with their own returns re-expressed and once rendered from the map of the odd keyframes
    alone (database windows hold those sweeps too, as their side frames: the rendering changes which points the
    moved sensor sees, not where they come from)."""
    from gspr.data.collection import without_boxes

    pipe = Pipeline.load(args.preset, args.model)
    db, queries = rendered_validation()
    protocols = {"moved": [without_boxes(moved(w, LATERAL_M, 180.0)) for s in VAL_SCENES
                           for w in scene_windows(s, parity=1)], "rendered": queries}
    db_desc, db_xy = describe_all(pipe, db), np.array([w.pose[:2, 3] for w in db])
    results = {"model": str(args.model or f"shipped {args.preset}"),
               "database_windows": len(db), "points_per_frame": {}}
    results["points_per_frame"]["database"] = float(np.median([len(f.lidar) for w in db for f in w.frames]))
    for name, queries in protocols.items():
        q_desc, q_xy = describe_all(pipe, queries), np.array([w.pose[:2, 3] for w in queries])
        results["points_per_frame"][name] = float(np.median([len(f.lidar) for w in queries for f in w.frames]))
        for radius in (9.0, 18.0):
            results[f"{name}@{radius:.0f}m"] = summary(first_hits(q_desc, q_xy, db_desc, db_xy, radius))
        print(name, results[f"{name}@9m"], flush=True)
    print(json.dumps(results, indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1) + "\n")


#: round 6's training revisits: each training window rendered this many times from a virtual vehicle moved
#: laterally by 3-9 m to either side, up to 2 m along, at any heading (the real revisit's shape, and wider)
TUNE_VARIANTS = 4
TUNE_LATERAL_M = (3.0, 9.0)
TUNE_ALONG_M = 2.0


def tune_variants(scene: str, centre: int) -> list[tuple[float, float, float]]:
    """(lateral m, along m, yaw deg) of the rendered revisits of one training window, drawn from a generator
    seeded by the scene's position in TRAIN_SCENES and the window centre."""
    rng = np.random.default_rng([TRAIN_SCENES.index(scene), centre, 6])
    out = []
    for _ in range(TUNE_VARIANTS):
        lateral = rng.choice([-1.0, 1.0]) * rng.uniform(*TUNE_LATERAL_M)
        out.append((float(lateral), float(rng.uniform(-TUNE_ALONG_M, TUNE_ALONG_M)), float(rng.uniform(0.0, 360.0))))
    return out


def shipped_cache(args):
    """(the cache ``--out`` claimed for the shipped model's scenes and voxel settings, ``put(key, window, xy,
    traversal)`` adding a window's voxel rows unless the key is there), for the training caches of rounds 6 and 11."""
    pipe = Pipeline.load(args.preset, args.model)
    vc = pipe.model.config.voxel
    cache = SceneCache.create(args.out)
    cache.claim(dataclasses.replace(pipe.config.record(3), voxel_sha256=fingerprint(vc)))

    def put(key: str, w: SensorWindow, xy, traversal: str) -> None:
        if key not in cache:
            cache.put(key, voxelize(build_scene(w, pipe.config).scene, vc).rows, tuple(xy), traversal)

    return cache, put


def cmd_tune_cache(args) -> None:
    """Round 6's training cache, under the shipped model's voxel settings: every keyframe window of the four
    scenes as driven, without boxes (traversal ``real/<scene>``), and for the two training scenes each window
    rendered from TUNE_VARIANTS moved sensors over the map of all that scene's keyframes (traversal
    ``real/<scene>-rendered``, position = the virtual vehicle's), so that training sees revisits from another
    lane and heading, which real training drives lack."""
    from gspr.data.collection import without_boxes

    cache, put = shipped_cache(args)
    for scene in TRAIN_SCENES + VAL_SCENES:
        world = np.concatenate([static_map(scene, 0), static_map(scene, 1)]) if scene in TRAIN_SCENES else None
        for w in scene_windows(scene):
            key = w.window_id.replace("/", ".")
            put(key, without_boxes(w), w.pose[:2, 3], f"real/{scene}")
            if world is None:
                continue
            for k, (lateral, along, yaw) in enumerate(tune_variants(scene, int(w.meta["frame"]))):
                if f"{key}.r{k}" not in cache:
                    view = rendered(w, world, lateral, yaw, along)
                    put(f"{key}.r{k}", view, view.pose[:2, 3], f"real/{scene}-rendered")
        print(scene, "cached", len(cache), flush=True)


def cmd_tune(args) -> None:
    """Round 6: fine-tune the shipped lidar-only weights under its own settings (cell sampling, centred clouds)
    on the tune cache, an epoch file each epoch (one pooling draw; ``finish --draws 24`` restores the shipped
    draws)."""
    from gspr.gdg.train import TrainConfig, Trainer

    shipped = Pipeline.load(args.preset, args.model).model
    config = TrainConfig(preset="fast-cpu", epochs=args.epochs, learning_rate=3e-5, positive=args.positive,
                         margin=args.margin, loss=args.loss, temperature=args.temperature,
                         augment_yaw_deg=180.0, position_noise_m=args.position_noise,
                         tuples_per_epoch=args.tuples, train_draws=args.train_draws, keep_epoch_models=True,
                         threads=args.threads,
                         val_traversals=REAL_VAL_TRAVERSALS, progress=False, seed=0)
    trainer = Trainer(SceneCache.open(args.cache), args.out, config,
                      dataclasses.replace(shipped.config, pool_draws=1))
    if not trainer.resume():
        trainer.model.load_state_dict(shipped.state_dict())
    print(trainer.run(), flush=True)


def probe_trainer(args, run_name: str):
    """(the shipped model, a trainer over ``--cache`` holding its weights' settings at one draw, the output path)
    for the probes: only the trainer's split and sampler are used; nothing is trained, so the run directory
    ``run_name`` beside the output is never written."""
    from gspr.gdg.train import TrainConfig, Trainer

    shipped = Pipeline.load(args.preset, args.model).model
    config = TrainConfig(preset="fast-cpu", epochs=1, progress=False, threads=args.threads,
                         val_traversals=REAL_VAL_TRAVERSALS)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    trainer = Trainer(SceneCache.open(args.cache), out.parent / run_name, config,
                      dataclasses.replace(shipped.config, pool_draws=1))
    return shipped, trainer, out


def misordered(sq: np.ndarray, sampler) -> float:
    """Over ``sampler``'s queries, the share of tuples as training draws them (2 positives, the harder counting,
    against 6 negatives; 200 draws a query, seed 0) whose positive lies beyond the nearest negative, given the
    squared distances ``sq`` between all windows."""
    rng = np.random.default_rng(0)
    return float(np.mean([(sq[q, rng.choice(sampler.positives(q), (200, 2))].max(1)
                           > sq[q, rng.choice(sampler.negatives(q), (200, 6))].min(1)).mean()
                          for q in sampler.queries]))


def cmd_tuple_gaps(args) -> None:
    """Probe (no training): on the tune cache's training windows, as the loss sees them at a step (training-mode
    forward, one pooling draw, no augmentation), how often a query's positive lies farther than its nearest
    negative, for the shipped weights and each ``--candidate``. On such a tuple, shrinking every distance lowers
    the lazy triplet (its hinge m + d_p - d_n falls towards m)."""
    import torch

    from gspr.gdg.checkpoint import load_model

    shipped, trainer, out = probe_trainer(args, "tuple-gaps-run")
    entries, sampler = trainer.train_entries, trainer.sampler
    results = {}
    for name, path in [("shipped", None)] + [(candidate_name(Path(c)), c) for c in args.candidate]:
        trainer.model.load_state_dict((load_model(path) if path else shipped).state_dict())
        trainer.model.train()
        with torch.no_grad():
            d = torch.cat([trainer.model(trainer._rows(entries[i:i + 9]), torch.Generator().manual_seed(i))
                           for i in range(0, len(entries), 9)]).numpy().astype(np.float64)
        sq = ((d[:, None, :] - d[None, :, :]) ** 2).sum(-1)
        farthest = [sq[q, sampler.positives(q)].max() > sq[q, sampler.negatives(q)].min() for q in sampler.queries]
        results[name] = {"queries": int(sampler.queries.size),
                         "hardest_positive_beyond_nearest_negative": float(np.mean(farthest)),
                         "tuples_positive_beyond_nearest_of_6": misordered(sq, sampler)}
        print(name, results[name], flush=True)
    out.write_text(json.dumps(results, indent=1) + "\n")


def cmd_draw_gaps(args) -> None:
    """Probe (no training): what the loss sees against what inference sees. On the training windows of
    ``--datasets`` of a cache, the shipped weights' descriptors from the training forward (random pooling, one
    draw, the first ``points`` rows, no augmentation) and from the inference forward (the cell order over the
    whole voxel sample) with 1 and with the shipped number of draws: how often a tuple's positive (the hardest of
    2) lies beyond the nearest of its 6 negatives, and the median squared distance between any two windows."""
    import torch

    from gspr.gdg.train import _xy
    from gspr.gdg.tuples import TupleSampler

    shipped, trainer, out = probe_trainer(args, "draw-gaps-run")
    entries = [e for e in trainer.train_entries if e.dataset in args.datasets]
    sampler = TupleSampler(_xy(entries, list(args.datasets)))
    results: dict = {"datasets": list(args.datasets), "windows": len(entries), "queries": int(sampler.queries.size)}

    def gaps(d: np.ndarray) -> dict:
        sq = ((d[:, None, :] - d[None, :, :]) ** 2).sum(-1)
        return {"tuples_positive_beyond_nearest_of_6": round(misordered(sq, sampler), 3),
                "median_squared_distance": round(float(np.median(sq[np.triu_indices(len(d), 1)])), 4)}

    model = trainer.model
    model.load_state_dict(shipped.state_dict())
    model.train()
    with torch.no_grad():
        d = torch.cat([model(trainer._rows(entries[i:i + 9]), torch.Generator().manual_seed(i))
                       for i in range(0, len(entries), 9)]).numpy()
    results["training forward: random pooling, 1 draw"] = gaps(d.astype(np.float64))
    print(results, flush=True)
    rows = lambda es: np.stack([trainer.cache.load(e.key)[: shipped.config.input_rows] for e in es])  # noqa: E731
    for draws in (1, shipped.config.pool_draws):
        m = shipped.with_settings(pool_draws=draws)
        d = np.concatenate([m.describe(rows(entries[i:i + 8])) for i in range(0, len(entries), 8)])
        results[f"inference forward: {shipped.config.pool_order} order, {draws} draws"] = gaps(d.astype(np.float64))
        print(results, flush=True)
    out.write_text(json.dumps(results, indent=1) + "\n")


#: the fidelity probe's protocols: the validation scenes' odd keyframes at the vehicle's own position, turned
#: 180 deg, against the as-driven database; a perfect renderer would score what the real scans score
FIDELITY = ("moved", "static", "rendered-nearest", "rendered-ray", "rendered-surfel")


ROAD_TREATMENTS = ("given", "on road", "flattened")


def treated(window: SensorWindow, treatment: str) -> SensorWindow:
    """The window with its poses "given", stood "on road" (``SensorWindow.on_road``) or "flattened"
    (:func:`map_sensor_pose`)."""
    if treatment == "on road":
        return window.on_road()
    if treatment == "flattened":
        return SensorWindow([dataclasses.replace(f, ego_pose=flattened(f.ego_pose)) for f in window.frames],
                            window.current, window.pose_kind, window.window_id, dict(window.meta))
    return window


def cmd_road_agreement(args) -> None:
    """Geometry only, the four training and validation scenes: how far a window's side frames put the road from
    the current frame's (``side_road_gaps``, road = label ROAD), under each pose treatment (RULE, planar poses).
    Each window and its labels are read once for all treatments."""
    from gspr.data.ground import side_road_gaps

    results = {}
    for s in TRAIN_SCENES + VAL_SCENES:
        seq = sequence(s)
        tilt = [float(np.degrees(np.arccos(np.clip(seq.ego_pose(i)[2, 2], -1, 1)))) for i in range(len(seq))]
        heights = [float(seq.ego_pose(i)[2, 3]) for i in range(len(seq))]
        row = {"ego_tilt_deg_max": round(max(tilt), 2), "ego_height_span_m": round(max(heights) - min(heights), 3)}
        gaps: dict[str, list[float]] = {t: [] for t in ROAD_TREATMENTS}
        for c in range(1, len(seq) - 1):
            window = next(seq.windows(3, [c]))
            road = [seq.labels(c - window.current + i) == Label.ROAD for i in range(len(window.frames))]
            for t in ROAD_TREATMENTS:
                gaps[t] += side_road_gaps(treated(window, t), road)
        for t, v in gaps.items():
            row[t] = {"median_m": round(float(np.median(v)), 3), "p90_m": round(float(np.percentile(v, 90)), 3),
                      "max_m": round(float(np.max(v)), 3)}
        results[s] = row
        print(s, row, flush=True)
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")


def cmd_fidelity(args) -> None:
    """Probe: how far the descriptor sees a re-rendered scan from the real one at the same pose. Queries are the
    validation scenes' odd keyframe windows turned 180 deg at their own position: as recorded (``moved``), without
    the points the renderer cannot return (moving objects, nearer than 2.5 m or beyond 80 m: ``static``), and
    rendered from the map of the odd keyframes with either pixel rule (``PICKS``) or ray-cast onto its surfels
    (:class:`SurfelMap`); the database is the even
    keyframes of the four scenes as driven. Validation scenes only."""
    from gspr.data.collection import without_boxes

    pipe = Pipeline.load(args.preset, args.model)
    db = [w for s in TRAIN_SCENES + VAL_SCENES for w in validation_database(s)]
    db_desc, db_xy = describe_all(pipe, db), np.array([w.pose[:2, 3] for w in db])
    protocols: dict[str, list[SensorWindow]] = {p: [] for p in FIDELITY}
    for s in VAL_SCENES:
        seq, world = sequence(s), static_map(s, parity=1)
        surfels = SurfelMap(world)
        for w in scene_windows(s, parity=1):
            protocols["moved"].append(without_boxes(moved(w, 0.0, 180.0)))
            protocols["static"].append(without_boxes(moved(static_frames(seq, w), 0.0, 180.0)))
            for pick in PICKS:
                protocols[f"rendered-{pick}"].append(rendered(w, world, 0.0, 180.0, pick=pick))
            protocols["rendered-surfel"].append(rendered(w, surfels, 0.0, 180.0))
    results = {"model": str(args.model or f"shipped {args.preset}"), "database_windows": len(db)}
    for name, queries in protocols.items():
        q_desc, q_xy = describe_all(pipe, queries), np.array([w.pose[:2, 3] for w in queries])
        results[name] = {"points_per_frame": float(np.median([len(f.lidar) for w in queries for f in w.frames])),
                         **summary(first_hits(q_desc, q_xy, db_desc, db_xy, 9.0))}
        print(name, results[name], flush=True)
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")


def static_frames(seq: LidarSequence, window: SensorWindow) -> SensorWindow:
    """The window's own returns less those a rendering cannot return: :func:`static_points`' and those beyond
    RENDER_RANGE_M."""
    frames = []
    for f in window.frames:
        i = int(round(f.timestamp / seq.config.frame_period_s))
        keep = static_points(seq, i, f.lidar) & (np.linalg.norm(f.lidar[:, :3], axis=1) < RENDER_RANGE_M[1])
        frames.append(Frame(f.timestamp, f.lidar[keep], f.lidar_to_ego, f.ego_pose, [], f.boxes))
    return SensorWindow(frames, window.current, window.pose_kind, window.window_id, dict(window.meta))


#: map views: each database window also described as seen from a virtual vehicle this far to either side,
#: rendered over its drive's map (same heading: the descriptor is trained for any heading)
VIEW_LATERAL_M = (7.0, -7.0)


def view_descriptors(pipe: Pipeline, windows: list[SensorWindow], world: np.ndarray) -> np.ndarray:
    """(len(VIEW_LATERAL_M), n, d) descriptors of each window's map views."""
    return np.stack([describe_all(pipe, [rendered(w, world, lat, 0.0) for w in windows]) for lat in VIEW_LATERAL_M])


def cmd_views(args) -> None:
    """Map views on the validation (scenes 0006 and 1072 as queries; no held-out scene): the four scenes'
    :func:`validation_database` with each window's views rendered over the map of its drive's even keyframes
    (the odd ones render the queries), against queries rendered 7 m left, 5 m left, 7 m right and at the
    vehicle's own position, each turned 180 deg."""
    pipe = Pipeline.load(args.preset, args.model)
    scenes = TRAIN_SCENES + VAL_SCENES
    db = {s: validation_database(s) for s in scenes}
    db_desc = describe_all(pipe, [w for s in scenes for w in db[s]])
    db_xy = np.array([w.pose[:2, 3] for s in scenes for w in db[s]])
    views = np.concatenate([view_descriptors(pipe, db[s], static_map(s, parity=0)) for s in scenes], axis=1)
    results = {"model": str(args.model or f"shipped {args.preset}"), "view_lateral_m": VIEW_LATERAL_M,
               "database_windows": len(db_xy)}
    query_maps = {s: static_map(s, parity=1) for s in VAL_SCENES}
    for lateral in (7.0, 5.0, -7.0, 0.0):
        queries = [rendered(w, query_maps[s], lateral, 180.0) for s in VAL_SCENES for w in scene_windows(s, parity=1)]
        q_desc, q_xy = describe_all(pipe, queries), np.array([w.pose[:2, 3] for w in queries])
        results[f"queries at {lateral:+.0f} m"] = {
            "as driven": summary(first_hits(q_desc, q_xy, db_desc, db_xy, 9.0)),
            "with views": summary(first_hits(q_desc, q_xy, db_desc, db_xy, 9.0, views))}
        print(lateral, results[f"queries at {lateral:+.0f} m"], flush=True)
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")


def cmd_views_heldout(args) -> None:
    """The held-out pair with map views, scored once under RULE, map views: the split, windows (without boxes)
    and hit radius of ``gspr eval run`` on ``docs/results/real-nuscenes``'s command; each database window's views
    rendered over the map of all its drive's keyframes."""
    from gspr.data.collection import open_dataset, without_boxes
    from gspr.eval.run import frame_table
    from gspr.eval.splits import SplitConfig, make_split

    pipe = Pipeline.load(args.preset, args.model)
    ds = open_dataset(REAL, EXTRINSIC)
    table, refs = frame_table(ds)
    split = make_split(table, SplitConfig(db_spacing_m=0.1, query_spacing_m=0.1), database_traversals=HELDOUT_DB,
                       query_traversals=["scene-0004"], name="held-out")
    window = {i: without_boxes(ds.window(*refs[i])) for i in (*split.database_ids, *split.query_ids)}
    db_desc = describe_all(pipe, [window[i] for i in split.database_ids])
    q_desc = describe_all(pipe, [window[i] for i in split.query_ids])
    views = []
    for s in HELDOUT_DB:
        ids = [i for i in split.database_ids if refs[i][0] == s]
        views.append(view_descriptors(pipe, [window[i] for i in ids], np.concatenate([static_map(s, 0),
                                                                                       static_map(s, 1)])))
    views = np.concatenate(views, axis=1)
    results = {"model": str(args.model or f"shipped {args.preset}"), "view_lateral_m": VIEW_LATERAL_M,
               "database_windows": int(split.num_database), "split": split.name}
    for radius in (9.0, 18.0):
        ranks = {"as driven": first_hits(q_desc, split.query_xy, db_desc, split.database_xy, radius),
                 "with views": first_hits(q_desc, split.query_xy, db_desc, split.database_xy, radius, views)}
        results[f"{radius:.0f} m"] = {k: {**summary(r), "first_hit_ranks": r} for k, r in ranks.items()}
        print(radius, results[f"{radius:.0f} m"], flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(results, indent=1) + "\n")


def gated_candidates(args) -> list[tuple[str, Path | None]]:
    """The shipped model, every candidate of each ``--run`` and each ``--candidate`` file (a rule's chosen
    epochs, or those that passed a gate), named run/file."""
    files = [p for r in args.run for p in candidate_files(r, args.draws)] + [Path(m) for m in args.candidate]
    return [("shipped", None)] + [(candidate_name(p), p) for p in files]


def candidate_name(path: Path) -> str:
    """run/file of a candidate model, through any link (the name its figures are stored under)."""
    return f"{path.resolve().parent.name}/{path.resolve().stem}"


def cmd_select_rendered(args) -> None:
    """Round 6's selection figures: each candidate (and the shipped model) on the re-rendered pseudo-revisit of
    :func:`cmd_rendered` (validation scenes only), top-1 and top-10 hits at 9 m; voxel rows computed once."""
    db, queries = rendered_validation()
    score_candidates(args.preset, gated_candidates(args), queries, db, args.out)


def cmd_separation(args) -> None:
    """Round 7's first gate on each candidate of ``--run`` (and the shipped model): the drive separation that
    ``tests/data/test_real_descriptor.py`` asserts (scene 0001 against scene 1072, windows without boxes)."""
    from gspr.eval.stability import drive_separation

    mine, theirs = sequence("scene-0001"), sequence("scene-1072")

    def separation(pipe: Pipeline) -> dict:
        r = drive_separation(lambda w: pipe.describe(w).descriptor, lambda i: unannotated(mine.load_frame(i)),
                             lambda i: unannotated(theirs.load_frame(i)))
        return {"consecutive": r.consecutive, "across": r.across, "margin": r.margin, "passes": r.margin > 0.05}

    each_candidate(args.preset, gated_candidates(args), args.out, separation)


class Validation:
    """RULE's pseudo-revisit, prepared for verification (no boxes, as a vehicle uploads): the database is the even
    keyframes of all four scenes as driven, the queries every scene's odd keyframes seen from the moved ego;
    descriptors and local maps computed once."""

    def __init__(self, pipe: Pipeline):
        from gspr.data.collection import without_boxes
        from gspr.verify import GeometryConfig, extract_geometry

        scenes = TRAIN_SCENES + VAL_SCENES
        self.db = [(s, without_boxes(w)) for s in scenes for w in scene_windows(s, parity=0)]
        self.queries = [(s, without_boxes(moved(w, LATERAL_M, 180.0))) for s in scenes
                        for w in scene_windows(s, parity=1)]
        gc = GeometryConfig()
        self.db_desc = describe_all(pipe, [w for _, w in self.db])
        self.q_desc = describe_all(pipe, [w for _, w in self.queries])
        self.db_maps = [extract_geometry(w, gc) for _, w in self.db]
        self.q_maps = [extract_geometry(w, gc) for _, w in self.queries]
        self.db_poses = np.stack([w.pose for _, w in self.db])

    def run(self, query_scenes, db_scenes, config) -> list[tuple[int, object, list[int]]]:
        """(query index, verification, descriptor ranking) of the queries of ``query_scenes`` against the database
        rows of ``db_scenes`` (database row numbers as place ids)."""
        from gspr.eval.verify import database_nearby
        from gspr.verify import Candidate, verify

        rows = np.array([i for i, (s, _) in enumerate(self.db) if s in db_scenes])
        maps, poses, desc = [self.db_maps[r] for r in rows], self.db_poses[rows], self.db_desc[rows]
        out = []
        for i, (s, _) in enumerate(self.queries):
            if s not in query_scenes:
                continue
            d = ((desc - self.q_desc[i]) ** 2).sum(axis=1)
            top = np.argsort(d, kind="stable")[:10]
            cands = [Candidate(int(rows[r]), float(d[r]), poses[r], maps[r]) for r in top]
            nearby = database_nearby(maps, poses, desc, self.q_desc[i], place_ids=rows)
            out.append((i, verify(self.q_maps[i], cands, config, nearby), [int(rows[r]) for r in top]))
        return out


def cmd_verify(args) -> None:
    """Geometric verification on the pseudo-revisit validation of RULE: AR@1/5/10 before and after, with and
    without the neighbour search, and the pose error against the virtual ego's pose."""
    from gspr.verify import VerifyConfig
    from gspr.verify.verify import relative_pose_error

    val = Validation(Pipeline.load(args.preset, args.model))
    db_xy = val.db_poses[:, :2, 3]
    results = {"queries": sum(s in VAL_SCENES for s, _ in val.queries), "database": len(val.db)}
    for neighbours in (0, 4):
        found = {"before": [], "after": []}
        t_err, y_err = [], []
        t = time.perf_counter()
        answers = val.run(VAL_SCENES, TRAIN_SCENES + VAL_SCENES, VerifyConfig(neighbours=neighbours))
        seconds = (time.perf_counter() - t) / max(len(answers), 1)
        for i, v, ranked in answers:
            w = val.queries[i][1]
            near = np.linalg.norm(db_xy - w.pose[:2, 3], axis=1) <= 9.0
            for key, order in (("before", ranked), ("after", [h.place_id for h in v.hits])):
                found[key].append(next((j for j, r in enumerate(order) if near[r]), 99))
            top = v.hits[0]
            if top.verified and near[top.place_id]:
                te, ye = relative_pose_error(top.pose, w.pose)
                t_err.append(te)
                y_err.append(ye)
        row = {key: {f"ar@{n}": round(100 * float(np.mean(np.array(r) < n)), 1) for n in (1, 5, 10)}
               for key, r in found.items()}
        row["pose_error"] = {"translation_m_median": float(np.median(t_err)), "translation_m_p95":
                             float(np.percentile(t_err, 95)), "yaw_deg_median": float(np.median(y_err)),
                             "yaw_deg_p95": float(np.percentile(y_err, 95)), "count": len(t_err)}
        row["verify_ms_per_query"] = 1e3 * seconds
        results[f"neighbours={neighbours}"] = row
        print(neighbours, row, flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(results, indent=1) + "\n")


def cmd_calibrate(args) -> None:
    """Real verification thresholds by gspr.eval.verify's calibration rule (RULE, real thresholds): mapped = the
    validation scenes' pseudo-revisits against the whole database; unmapped = each pair of scenes' queries
    against a database of the other pair only (0006 + 1072 against 0001 + 0005, and the reverse)."""
    from gspr.eval.verify import calibrate_thresholds
    from gspr.verify import VerifyConfig, VerifyThresholds

    val = Validation(Pipeline.load(args.preset, args.model))
    db_xy = val.db_poses[:, :2, 3]
    config = VerifyConfig()
    mapped = []
    for i, v, _ in val.run(VAL_SCENES, TRAIN_SCENES + VAL_SCENES, config):
        right = bool(v.hits) and float(np.linalg.norm(db_xy[v.hits[0].place_id] - val.queries[i][1].pose[:2, 3])) <= 9.0
        mapped.append((v.hits[0].fitness if v.hits else 0.0, right))
    unmapped = [v.hits[0].fitness if v.hits else 0.0
                for q, d in ((VAL_SCENES, TRAIN_SCENES), (TRAIN_SCENES, VAL_SCENES))
                for _, v, _ in val.run(q, d, config)]
    source = ("calibrated on real nuScenes scenes 0001, 0005, 0006, 1072 (pseudo-revisits, recipes/real_lidar.py "
              "calibrate; rule: gspr.eval.verify)")
    thresholds = calibrate_thresholds(mapped, unmapped, VerifyThresholds(), source)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "verify_thresholds.json").write_text(json.dumps(thresholds.to_dict(), indent=1) + "\n")
    summary = {"thresholds": thresholds.to_dict(), "mapped": len(mapped), "mapped_right": sum(r for _, r in mapped),
               "unmapped": len(unmapped),
               "mapped_best_fitness": [round(f, 4) for f, _ in mapped],
               "unmapped_best_fitness": [round(f, 4) for f in unmapped]}
    (out / "calibration.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps({k: v for k, v in summary.items() if not k.endswith("fitness")}), flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("cache", "select", "train", "sim", "stability", "finish", "cells", "ship", "verify", "calibrate",
                 "rendered", "tune-cache", "tune", "select-rendered", "separation", "tuple-gaps", "fidelity", "views",
                 "views-heldout", "road-agreement", "street-cache", "street-select",
                 "draw-gaps", "street-centre"):
        s = sub.add_parser(name)
        s.add_argument("--preset", default="lidar-only")
        s.add_argument("--model", default=None)
    sub.choices["cache"].add_argument("--out", required=True)
    sub.choices["street-cache"].add_argument("--out", required=True)
    for name in ("street-cache", "street-select", "street-centre"):
        sub.choices[name].add_argument("--data", default=str(REPO / "data" / "streets"), help="the towns' root")
    sub.choices["street-select"].add_argument("--run", nargs="*", default=[])
    sub.choices["street-select"].add_argument("--draws", type=int, default=CELL_DRAWS)
    sub.choices["street-select"].add_argument("--candidate", nargs="*", default=[])
    sub.choices["street-select"].add_argument("--out", default=None)
    sub.choices["street-centre"].add_argument("--out", required=True)
    sub.choices["street-centre"].add_argument("--machine", required=True, help="the CPU the figures were made on")
    sub.choices["draw-gaps"].add_argument("--cache", required=True)
    sub.choices["draw-gaps"].add_argument("--datasets", nargs="+", default=["real", "sim-seed31"])
    sub.choices["draw-gaps"].add_argument("--threads", type=int, default=2)
    sub.choices["draw-gaps"].add_argument("--out", required=True)
    sub.choices["sim"].add_argument("--cache", required=True)
    sub.choices["sim"].add_argument("--data", required=True)
    sub.choices["train"].add_argument("--cache", required=True)
    sub.choices["train"].add_argument("--out", required=True)
    sub.choices["train"].add_argument("--epochs", type=int, default=8)
    sub.choices["train"].add_argument("--position-noise", type=float, default=0.0)
    sub.choices["finish"].add_argument("--run", required=True)
    sub.choices["finish"].add_argument("--draws", type=int, default=POOL_DRAWS)
    sub.choices["tune-cache"].add_argument("--out", required=True)
    sub.choices["tune"].add_argument("--cache", required=True)
    sub.choices["tune"].add_argument("--out", required=True)
    sub.choices["tune"].add_argument("--epochs", type=int, default=6)
    sub.choices["tune"].add_argument("--tuples", type=int, default=150, help="tuples per epoch")
    sub.choices["tune"].add_argument("--positive", choices=("hardest", "best"), default="hardest")
    sub.choices["tune"].add_argument("--position-noise", type=float, default=0.01)
    sub.choices["tune"].add_argument("--threads", type=int, default=1)
    sub.choices["tune"].add_argument("--train-draws", type=int, default=1, help="pooling draws a training descriptor")
    sub.choices["tune"].add_argument("--margin", type=float, default=DEFAULT_MARGIN, help="the lazy triplet's margin")
    sub.choices["tune"].add_argument("--loss", choices=LOSSES, default="triplet")
    sub.choices["tune"].add_argument("--temperature", type=float, default=DEFAULT_TEMPERATURE,
                                      help="InfoNCE's temperature")
    sub.choices["select-rendered"].add_argument("--run", nargs="*", default=[])
    sub.choices["select-rendered"].add_argument("--draws", type=int, default=CELL_DRAWS)
    sub.choices["select-rendered"].add_argument("--candidate", nargs="*", default=[],
                                                help="candidate files besides --run's (those that passed a gate)")
    sub.choices["select-rendered"].add_argument("--out", default=None)
    sub.choices["separation"].add_argument("--run", nargs="*", default=[])
    sub.choices["separation"].add_argument("--draws", type=int, default=CELL_DRAWS)
    sub.choices["separation"].add_argument("--candidate", nargs="*", default=[], help="candidate files besides --run's")
    sub.choices["separation"].add_argument("--out", default=None)
    sub.choices["tuple-gaps"].add_argument("--cache", required=True)
    sub.choices["tuple-gaps"].add_argument("--candidate", nargs="*", default=[])
    sub.choices["tuple-gaps"].add_argument("--threads", type=int, default=1)
    sub.choices["tuple-gaps"].add_argument("--out", required=True)
    sub.choices["cells"].add_argument("--out", required=True)
    sub.choices["stability"].add_argument("--run", default=None, help="every candidate of a run (or --model)")
    sub.choices["stability"].add_argument("--out", default=None)
    sub.choices["stability"].add_argument("--draws", type=int, default=POOL_DRAWS)
    sub.choices["ship"].add_argument("--candidate", required=True)
    sub.choices["ship"].add_argument("--select", required=True, help="select's JSON with the candidate's figures")
    sub.choices["ship"].add_argument("--stability", required=True, help="stability's JSON")
    sub.choices["ship"].add_argument("--round", required=True, help="the RULE round that selected it")
    sub.choices["ship"].add_argument("--out", default=str(REPO / "gspr" / "models" / "lidar-only.pt"))
    sub.choices["select"].add_argument("--run", default=None)
    sub.choices["select"].add_argument("--out", default=None)
    sub.choices["select"].add_argument("--skip-shipped", action="store_true")
    sub.choices["select"].add_argument("--candidate", nargs="*", default=[], help="candidate files besides --run's")
    sub.choices["verify"].add_argument("--out", default=None)
    sub.choices["calibrate"].add_argument("--out", required=True)
    sub.choices["rendered"].add_argument("--out", default=None)
    for name in ("fidelity", "views", "views-heldout", "road-agreement"):
        sub.choices[name].add_argument("--out", required=True)
    args = p.parse_args()
    commands = {"verify": cmd_verify, "calibrate": cmd_calibrate,
                "cache": cmd_cache, "sim": cmd_sim, "train": cmd_train, "finish": cmd_finish, "select": cmd_select,
                "stability": cmd_stability, "cells": cmd_cells, "ship": cmd_ship, "rendered": cmd_rendered,
                "tune-cache": cmd_tune_cache, "tune": cmd_tune, "select-rendered": cmd_select_rendered,
                "separation": cmd_separation, "tuple-gaps": cmd_tuple_gaps, "fidelity": cmd_fidelity,
                "views": cmd_views, "views-heldout": cmd_views_heldout, "road-agreement": cmd_road_agreement,
                "street-cache": cmd_street_cache, "street-select": cmd_street_select, "draw-gaps": cmd_draw_gaps,
                "street-centre": cmd_street_centre}
    commands[args.cmd](args)


if __name__ == "__main__":
    main()
