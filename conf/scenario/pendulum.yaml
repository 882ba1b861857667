# @package _global_
# The pendulum runs the paper's settings (conf/policy, conf/optim) as they are: nothing to add.
