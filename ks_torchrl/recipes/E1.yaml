base: base
name: E1
env:
  target: E1
apg:
  # the final DDPG actor fine-tuned through the differentiable closed loop (APG, minimum-time
  # surrogate over 30 time units: E1 takes longer than 20; README, "Controllers at the plant's limit")
  finetune: true
  horizon: 30.0
