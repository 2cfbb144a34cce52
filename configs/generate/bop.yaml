# BOP-style "PBR" training data for one BOP dataset's objects (generate.py --targets LIB [--distractors LIB2]
# --preset bop [--camera BOP/camera.json] [--match-test BOP/test]): the dataset's objects at their true size and
# obj_ids among distractors from another library. Only what differs from paper.yaml.
preset: bop
objects:
  count: [15, 20]            # distractors per scene (BlenderProc's BOP recipes: about as many as targets)
targets:
  count: [20, 20]            # targets per scene, drawn with replacement
cameras:
  count: 5                   # views per settled pile: a view costs a render, not another physics settle
  radius: [0.5, 1.3]         # table-top distances (BlenderProc's LM recipe: 0.61-1.24 m); --match-test sets
  elevation_deg: [5.0, 89.0] # both from the test split's ground-truth poses
