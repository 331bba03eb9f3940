//! The accuracy/cost study's quick mode shows the expected trends.

use treesph::cost::{gravity_study, run, CostOptions};

#[test]
fn smaller_opening_angle_gives_smaller_error_and_more_time() {
    // θ from 0.2 to 1.0 changes the force error by ~100× and the time by ~10× (quadrupole,
    // N = 4000): monotone errors are a property of the method; for time only the extremes are
    // compared, a factor far above timing noise.
    let points = gravity_study(4000, &[0.2, 0.4, 0.6, 0.8, 1.0], &[]);
    for order in ["monopole", "quadrupole"] {
        let series: Vec<_> = points.iter().filter(|p| p.series == order).collect();
        assert_eq!(series.len(), 5);
        for pair in series.windows(2) {
            assert!(pair[0].error < pair[1].error, "{order}: error must grow with θ: {:?} vs {:?}", pair[0], pair[1]);
        }
        assert!(
            series[0].seconds > 2.0 * series[4].seconds,
            "{order}: θ = 0.2 must cost more than θ = 1.0: {:?}",
            series
        );
    }
}

#[test]
fn quick_study_writes_csv_plots_and_report() {
    let out_dir = std::env::temp_dir().join(format!("treesph-cost-{}", std::process::id()));
    let points = run(&CostOptions { quick: true, out_dir: out_dir.clone() }, &mut |_| {}).unwrap();
    for study in ["gravity", "hydro", "sod", "integration", "resolution"] {
        assert!(points.iter().any(|p| p.study == study), "no {study} points");
        assert!(out_dir.join(format!("pareto_{study}.png")).exists());
    }
    assert!(points.iter().all(|p| p.error.is_finite() && p.seconds > 0.0), "{points:?}");
    let report = std::fs::read_to_string(out_dir.join("report.md")).unwrap();
    assert!(report.contains("Fitted cost exponent"));
    let csv = std::fs::read_to_string(out_dir.join("cost.csv")).unwrap();
    assert_eq!(csv.lines().count(), points.len() + 1);
    std::fs::remove_dir_all(&out_dir).ok();
}
