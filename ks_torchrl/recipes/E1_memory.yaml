# E1 from the sensors by a recurrent actor: the 8-frame window and a GRU memory of the whole
# episode (network.memory=gru, agents/networks.py MemoryActor), trained by DDPG on sequences of
# 10 steps of one episode (TorchRL's SliceSampler; the first 2 only refresh the memory), the
# critic reading the state (asymmetric, feed-forward); then the apg stage backpropagates through
# the memory and the solver (uses the model). The ddpg stage's policy is the model-free result.
# Figures: (docs/results.md, "Memory in the actor").
base: E1_sensors
name: E1_memory
compile: false   # the recurrent loss recompiles under torch.compile: 7 updates/s against 32 eager (bench train)
network:
  memory: gru
  memory_size: 64
buffer:
  prioritized: false
  slice_len: 10
  burn_in: 2
loss:
  n_steps: 1   # one-step targets: the next-step memory of an n-step target is not the stored one's step
