tensorboard: false
per_member: 8
figures: false
