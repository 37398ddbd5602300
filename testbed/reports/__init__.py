"""What people look at: the battery's HTML report and its plots, camera contact sheets,
trajectory pictures and top-down views. Everything here takes values or result files,
never an episode to run.
"""
