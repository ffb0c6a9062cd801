"""Old home of metrics, figures and run directories (until the callers use the new modules)."""

from cndsc_analysis.figures import (  # noqa: F401
    FIGURES,
    plot_function_estimates,
    plot_tracking,
    plot_weight_norms,
    run_label,
    write_figures,
)
from cndsc_analysis.metrics import (  # noqa: F401
    KIND_LABELS,
    compute_metrics,
    estimate_errors,
    match_stamps,
    metrics_markdown,
    tracking_error,
)
from cndsc_analysis.run_dir import analyze_run_dir, load_summary  # noqa: F401
