# Sweeps on a SLURM cluster through submitit (hydra-submitit-launcher): one job per run, one task per GPU
# (Lightning reads SLURM's environment for multi-node DDP), requeued on preemption or timeout, where
# ckpt_path=last resumes the run folder's last.ckpt.
#   fsnet-train -m hydra/launcher=slurm trainer=ddp trainer.devices=4 ckpt_path=last \
#       hydra.launcher.partition=gpu +experiment=g2l,g2l_dr,med1,med2,med3,med4,med5 seed=1,2,3
defaults:
  - submitit_slurm

timeout_min: 1440
nodes: ${oc.select:trainer.num_nodes,1}
tasks_per_node: ${trainer.devices}
gpus_per_node: ${trainer.devices}
cpus_per_task: 8
mem_gb: 64
max_num_timeout: 5        # requeues after a timeout or preemption (each resumes with ckpt_path=last)
partition: null
additional_parameters: {}
