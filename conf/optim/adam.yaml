# Adam on the expected return; iterations: steps
method: adam
iterations: 300
