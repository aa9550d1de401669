base: base
name: E2
env:
  target: E2
