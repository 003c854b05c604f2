# Sourced by the scripts: the virtual environment and the MPI launcher of scripts/setup.
here=${here:-$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)}
export PARSPH_VENV=${PARSPH_VENV:-$here/.venv}
export PARSPH_PYTHON=$PARSPH_VENV/bin/python
export PATH=$PARSPH_VENV/bin:$PATH
# The .mpich names stay right even if an OpenMPI package flips the plain ones.
export PARSPH_MPIEXEC=${PARSPH_MPIEXEC:-$(command -v mpiexec.mpich || command -v mpiexec)}
# Off-screen rendering through EGL (no display needed).
export VTK_DEFAULT_OPENGL_WINDOW=${VTK_DEFAULT_OPENGL_WINDOW:-vtkEGLRenderWindow}
# Where numba keeps compiled kernels between runs.
export NUMBA_CACHE_DIR=${NUMBA_CACHE_DIR:-$HOME/.cache/parsph/numba}
