# conda-forge recipe (noarch: python). For a local build from this checkout:
#   conda build recipe/ -c conda-forge
# For staged-recipes, replace `source: path` by the PyPI sdist:
#   url: https://pypi.org/packages/source/o/openmm_chain/openmm_chain-{{ version }}.tar.gz
#   sha256: <of that file>
{% set name = "openmm-chain" %}
{% set version = "0.1.0" %}
{% set python_min = "3.10" %}  {# requires-python of pyproject.toml #}

package:
  name: {{ name }}
  version: {{ version }}

source:
  path: ..

build:
  number: 0
  noarch: python
  script: {{ PYTHON }} -m pip install . -vv --no-deps --no-build-isolation
  entry_points:
    - openmm-chain = openmm_chain.cli:main

requirements:
  host:
    - python {{ python_min }}
    - pip
    - setuptools >=77
    - wheel
  run:
    - python >={{ python_min }}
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
  run_constrained:
    - dask >=2024.1
    - distributed >=2024.1

test:
  requires:
    - python {{ python_min }}
    - pip
  imports:
    - openmm_chain
    - openmm_chain.plots
  commands:
    - pip check
    - openmm-chain --help
    - openmm-chain relax --engine reference --n 200 --dmax 0.5

about:
  license: MIT
  license_family: MIT
  license_file: LICENSE
  summary: Prestrained 1D elastic spring networks as OpenMM simulations, checked against an exact NumPy/SciPy solver
  description: |
    Masses on a line, springs along the links of a Watts-Strogatz, scale-free or End-Hub
    network, random zero-mean prestrain of the rest lengths and a short-range repulsion,
    relaxed by OpenMM or by an exact NumPy/SciPy solver. Reproduces the figures and
    claims of Adam, Bagnoli, Fanelli, Mahadevan and Paoletti, "Prestrain-induced
    contraction in 1D random elastic chains" (arXiv:2110.11049).

extra:
  # conda-forge needs at least one maintainer's GitHub handle here before submission
  recipe-maintainers: []
