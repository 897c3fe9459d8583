# Where data, logs and outputs live. Relative paths are relative to the directory the command runs in;
# the environment variables let a user point every command at real data without editing configs.
data_dir: ${oc.env:FSNET_DATA,data}
log_dir: ${oc.env:FSNET_LOGS,logs}
output_dir: ${hydra:runtime.output_dir}
