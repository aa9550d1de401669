# K40_easy with the amplitudes bounded by 3: the local proportional law no longer laminarises (0/128; its
# distance stays near 0.5 of Re/n), LQR on the full state does. The learner's task. The pretrain stage
# trains the local actor on the 32 x 32 plant (K40_32: DAgger on the proportional law clipped at 3, model-free,
# then 120 APG iterations through the differentiable closed loop, which uses the model); its weights then run here.
base: K40_easy
name: K40
pretrain:
  recipe: K40_32
env:
  action_bound: 3.0
