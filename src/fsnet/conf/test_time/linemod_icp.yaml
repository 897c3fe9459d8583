# @package test_time
# fsnet-eval's test-time choices for instance-level (BOP) data that its validation frames chose for the 40-epoch
# LINEMOD CPU run (README "LINEMOD"; results/test_time/linemod_cpu_40_epochs_icp_*.txt): ICP against the object
# models from 12 turns of the estimate, every pair inside a gate shrinking from 3 to 1 cm, the start with the most
# object points within 6 mm kept, the symmetric objects as the network gives them, the sphere on the box points'
# median. For another run, check them with experiments/test_time_sweep.py --around ... first.
#   fsnet-eval pose_ckpt=PATH data=linemod_synthetic +test_time=linemod_icp [test_time.icp_iterations=50 ...]
icp_iterations: 30
icp_keep_fraction: 1.0
icp_yaw_steps: 6
icp_yaw_step_deg: 30.0
icp_gate_start: 0.03
icp_gate_end: 0.01
icp_inlier_distance: 0.006
icp_symmetric: false
centre: [box_median]
