# The paper's 27 LaFAN1 clips retargeted to the G1: 12 walk, 4 run, 2 sprint, 3 jumps, 6 fallAndGetUp.
#
# The file names below are taken from the public listing of the Hugging Face dataset
# lvhaidong/LAFAN1_Retargeting_Dataset (folder g1/, CSV at 30 fps, root quaternion x y z w).
# The dataset is not reachable from where hmpzoo was written: whoever has access must pin
# `hub.revision` to a 40-hex commit of the dataset (e.g. `huggingface-cli` or the dataset's
# "History" page) before `hmpzoo motion fetch` downloads anything, and should check the names.
# With a local copy instead, replace `hub:` by `path: /where/LAFAN1_Retargeting_Dataset`.
# License: CC BY-NC-ND 4.0 (non-commercial, no derivatives): never commit the clips.
kind: motion_set
name: lafan1_g1_paper
description: LaFAN1 retargeted to G1, the 27 clips of the paper (walk, run, sprint, jumps, fall and get up)
note: LaFAN1 (CC BY-NC-ND 4.0) retargeted to the G1 by lvhaidong; the paper's training set
fps: 50
sample_by: duration
sources:
  - type: lafan1_csv
    hub:
      repo_id: lvhaidong/LAFAN1_Retargeting_Dataset
      revision: null  # pin me: a 40-hex commit of the dataset
    fps: 30
    clips:
      # walk (12)
      - g1/walk1_subject1
      - g1/walk1_subject2
      - g1/walk1_subject5
      - g1/walk2_subject1
      - g1/walk2_subject3
      - g1/walk2_subject4
      - g1/walk3_subject1
      - g1/walk3_subject2
      - g1/walk3_subject3
      - g1/walk3_subject4
      - g1/walk3_subject5
      - g1/walk4_subject1
      # run (4)
      - g1/run1_subject2
      - g1/run1_subject5
      - g1/run2_subject1
      - g1/run2_subject4
      # sprint (2)
      - g1/sprint1_subject2
      - g1/sprint1_subject4
      # jumps (3)
      - g1/jumps1_subject1
      - g1/jumps1_subject2
      - g1/jumps1_subject5
      # fall and get up (6)
      - g1/fallAndGetUp1_subject1
      - g1/fallAndGetUp1_subject4
      - g1/fallAndGetUp1_subject5
      - g1/fallAndGetUp2_subject2
      - g1/fallAndGetUp2_subject3
      - g1/fallAndGetUp3_subject1
