tensorboard: true
per_member: 8
figures: true
