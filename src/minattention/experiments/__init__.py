"""The paper's experiments as data, and the loader/validator of experiment TOML files.

``experiment1.toml`` and ``experiment2.toml`` (shipped with the package) are Section IV's two
experiments; user configurations use the same format (see :mod:`._config`).

>>> from minattention.experiments import experiment_config, build_experiment
>>> cfg = experiment_config(1)
>>> built = build_experiment(cfg)          # system, rho0, AttentionProblem, initial-law kwargs
"""

from ._config import (
    SHIPPED_EXPERIMENTS,
    ArmConfig,
    BuiltExperiment,
    CostConfig,
    DensityConfig,
    ExperimentConfig,
    GridConfig,
    InitialLawConfig,
    LimitsConfig,
    StudyConfig,
    SolverConfig,
    TargetConfig,
    TaskConfig,
    build_experiment,
    build_solver,
    config_from_dict,
    config_from_saved,
    config_hash,
    config_to_dict,
    config_to_toml,
    experiment_config,
    experiment_path,
    load_config,
    parse_config,
    system_of,
    with_overrides,
)
from ._reference import KEY_DOCS, config_reference_markdown, config_template
from ._report import ARM_REPORT, OUTPUT_REPORT, ErrorPart, Report, report_of, report_of_dict
from ._schema import _SCHEMA as SCHEMA
from ._studies import GoalStudy, goal_cases, goal_study, parameter_cases, with_parameter_values

__all__ = [
    "Report",
    "ErrorPart",
    "ARM_REPORT",
    "OUTPUT_REPORT",
    "report_of",
    "report_of_dict",
    "SCHEMA",
    "KEY_DOCS",
    "config_template",
    "config_reference_markdown",
    "SHIPPED_EXPERIMENTS",
    "ArmConfig",
    "BuiltExperiment",
    "CostConfig",
    "DensityConfig",
    "ExperimentConfig",
    "GridConfig",
    "InitialLawConfig",
    "SolverConfig",
    "TargetConfig",
    "LimitsConfig",
    "StudyConfig",
    "TaskConfig",
    "build_experiment",
    "build_solver",
    "config_from_dict",
    "config_from_saved",
    "system_of",
    "config_hash",
    "config_to_dict",
    "config_to_toml",
    "experiment_config",
    "experiment_path",
    "load_config",
    "parse_config",
    "with_overrides",
    "GoalStudy",
    "goal_study",
    "goal_cases",
    "parameter_cases",
    "with_parameter_values",
]
