method: adam
iterations: 300
lr: 0.01
