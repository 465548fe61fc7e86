# scripts/env.sh — environment for running pdfactor and its ROS 2 tooling. Source it (bash):
#
#   source scripts/env.sh
#
# Sets ROS_DISTRO, RMW_IMPLEMENTATION, the FastDDS profile (4 MB socket buffers for
# rclpy participants) and puts .venv/bin on PATH. ROS_DOMAIN_ID is left as it is.
#
# LD_LIBRARY_PATH is deliberately not touched: the venv's ros_wheels_bootstrapper .pth hook
# sets it (and re-execs) for every .venv/bin/python process, and the Rust binary speaks DDS
# through RustDDS without linking any ROS library. Only the C++ tools shipped in the venv
# (e.g. .venv/bin/fast-discovery-server) would need it: run those with
#   LD_LIBRARY_PATH="$PDFACTOR_VENV_LD_LIBRARY_PATH" <tool>
_pdfactor_env_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export PDFACTOR_ROOT="$_pdfactor_env_root"
export ROS_DISTRO=jazzy
export RMW_IMPLEMENTATION=rmw_fastrtps_cpp
export FASTRTPS_DEFAULT_PROFILES_FILE="$_pdfactor_env_root/scripts/fastdds_profile.xml"
case ":${PATH}:" in
    *":$_pdfactor_env_root/.venv/bin:"*) ;;
    *) export PATH="$_pdfactor_env_root/.venv/bin:$PATH" ;;
esac
PDFACTOR_VENV_LD_LIBRARY_PATH="$_pdfactor_env_root/.venv/lib"
for _pdfactor_d in "$_pdfactor_env_root"/.venv/lib/python3.11/site-packages/ros_*.libs; do
    [ -d "$_pdfactor_d" ] && PDFACTOR_VENV_LD_LIBRARY_PATH="$PDFACTOR_VENV_LD_LIBRARY_PATH:$_pdfactor_d"
done
export PDFACTOR_VENV_LD_LIBRARY_PATH
unset _pdfactor_env_root _pdfactor_d
