# @package _global_
# each member's dependent GP over itself and its fleet.top_k most correlated members (C learned by a
# selection fit over every member's newest fleet.select_episodes episodes): one model of k + 1
# members per member, so the cost grows linearly in the fleet size
fleet:
  strategy: top_k
experiment:
  data: top_k
model:
  coupling: dependent
