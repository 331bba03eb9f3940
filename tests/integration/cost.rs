//! The accuracy/cost study's quick mode shows the expected trends.

use treesph::cost::{gravity_study, run, CostOptions};

#[test]
fn smaller_opening_angle_gives_smaller_error_and_more_work() {
    // θ from 0.2 to 1.0 changes the force error by ~100× and the work by several times
    // (quadrupole, N = 4000): monotone errors and monotone interaction counts are properties of
    // the method. Cost is asserted on the exact interaction counter, never on wall time (the
    // machine is shared and tests run in parallel); the study's report shows the wall times.
    let points = gravity_study(4000, &[0.2, 0.4, 0.6, 0.8, 1.0], &[]);
    for order in ["monopole", "quadrupole"] {
        let series: Vec<_> = points.iter().filter(|p| p.series == order).collect();
        assert_eq!(series.len(), 5);
        for pair in series.windows(2) {
            assert!(pair[0].error < pair[1].error, "{order}: error must grow with θ: {:?} vs {:?}", pair[0], pair[1]);
        }
        for pair in series.windows(2) {
            assert!(
                pair[0].interactions > pair[1].interactions,
                "{order}: work must fall as θ grows: {} vs {}",
                pair[0].interactions,
                pair[1].interactions
            );
        }
        // Against direct summation's N(N − 1) pairs: at N = 4000 a group walk (groups of up to
        // 96 targets share one list) at θ = 0.2 is close to the direct sum (0.86 of it, measured)
        // and at θ = 1 a fifth of it (0.19). A walk that opens everything fails the second
        // bar, one that ignores θ the first.
        let direct_pairs = (4000 * 3999) as f64;
        let (fine, coarse) =
            (series[0].interactions as f64 / direct_pairs, series[4].interactions as f64 / direct_pairs);
        assert!(
            fine > 0.5 && coarse < 0.25,
            "{order}: θ = 0.2 does {fine:.3} of direct summation's pairs, θ = 1.0 {coarse:.3}"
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
    for series in ["gravity evaluation", "gravity evaluation mixed"] {
        assert!(report.contains(&format!("Cost per particle of {series} from N = 2000 to 8000")), "{series}");
    }
    // The counted work beside the times: every size's visits and terms, their growth reported.
    for series in ["node visits", "multipole terms", "particle terms"] {
        let counted: Vec<&treesph::cost::Point> =
            points.iter().filter(|p| p.study == "resolution_work" && p.series == series).collect();
        assert!(counted.len() >= 2 && counted.iter().all(|p| p.error > 0.0), "{series}: {counted:?}");
    }
    assert!(
        report.contains("Work per particle of gravity evaluation from N = 2000 to 8000 (counted walks): node visits")
    );
    // Every Markdown table row has as many cells as its header: a `|` inside a cell (the
    // integration metric `max |dE/E0|`) must be escaped, or the table breaks on rendering.
    let cells = |line: &str| line.replace("\\|", "").matches('|').count();
    let mut header = None;
    for line in report.lines() {
        if !line.starts_with('|') {
            header = None;
            continue;
        }
        match header {
            None => header = Some(cells(line)),
            Some(n) => assert_eq!(cells(line), n, "table row with a different cell count: {line}"),
        }
    }
    let csv = std::fs::read_to_string(out_dir.join("cost.csv")).unwrap();
    assert_eq!(csv.lines().count(), points.len() + 1);
    std::fs::remove_dir_all(&out_dir).ok();
}

#[test]
fn integration_runs_past_the_ppm_time_are_measured_against_the_ppm_core() {
    // Every integration run that reaches t = 0.8 also gives its core density's median
    // |log10 ρ/ρ_PPM| (0.02 < r < 0.08) against the Steinmetz & Müller (1993) solution. On the
    // 1,472-particle lattice the core is resolved by a few dozen particles, so the deviation is
    // large but bounded: the `treesph validate` ladder measures 0.49 dex at N = 1472 (0.29 at
    // 10⁴; validation/evrard/results.md), this run 0.54 (printed; the gadget_1472 lattice with
    // tight gravity at Courant 0.1).
    // Bars: above 0.01 (an unresolved core cannot match to 2 %: a zero means the metric
    // compared the profile with itself) and below 1 (an order of magnitude off means the
    // profile was taken at the wrong time or radius).
    use treesph::cost::integration_study;
    let points = integration_study(0.8, &[0.1], &[], &[], &[0.1]).unwrap();
    let ppm: Vec<_> = points.iter().filter(|p| p.study == "integration_ppm").collect();
    let energy = points.iter().filter(|p| p.study == "integration").count();
    assert_eq!(ppm.len(), energy, "one PPM point per run: {points:?}");
    for p in &ppm {
        eprintln!("{} Courant {}: core dex(rho) = {:.3}, {} updates", p.series, p.parameter, p.error, p.interactions);
        assert!(p.error > 0.01 && p.error < 1.0, "{p:?}");
    }
}
