# K40_easy with the amplitudes bounded by 3: the local proportional law no longer laminarises (its
# final distance stays near 0.5 of Re/n). The learner's task.
base: K40_easy
name: K40
env:
  action_bound: 3.0
