# Adam on the expected return; iterations: steps
method: adam
iterations: 300
lr: 0.01
