"""Tasks as data: ``task.yaml`` loading and validation, success predicates, dust markers, the
randomisation levels and the seeded scene sampler that draws scenes from them."""
