# conda environment for openmm_chain (conda-forge names: PyPI's `tables` is `pytables`,
# matplotlib without a GUI toolkit is `matplotlib-base`).
#   conda env create -f environment.yml && conda activate openmm-chain
# installs the dependencies and this checkout (editable); drop the last two lines to
# install only the dependencies.
name: openmm-chain
channels:
  - conda-forge
dependencies:
  - python >=3.10
  - openmm >=8.1
  - numpy >=1.26
  - scipy >=1.11
  - networkx >=3.2
  - mdtraj >=1.10
  - pytables >=3.9
  - matplotlib-base >=3.8
  - tqdm >=4.66
  - threadpoolctl >=3.1
  - pymetis >=2025.2
  - cvxopt >=1.3
  - numba >=0.60
  # the [dask] extra: sweeps on a Dask cluster
  - dask >=2024.1
  - distributed >=2024.1
  # notebooks and pandas tables (examples/)
  - pandas
  - jupyterlab
  - pip
  - pip:
      - -e .   # this checkout; its dependencies are the conda packages above
