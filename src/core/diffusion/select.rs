//! Densest-mode selection among sampled candidates.
//!
//! The density of candidate `i` is the share of candidates (itself included) whose translation
//! lies within `radius` of its own. Candidates are ranked by density, ties broken by the mean
//! distance to those neighbours (the one nearest the centre of its cluster first), then by
//! index. The first of the ranking is the chosen action.

/// Ranking of candidates, best first, with each candidate's density (0..1).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModeRanking {
    /// Candidate indices, best first.
    pub order: Vec<usize>,
    /// `density[i]` of candidate `i` (not reordered).
    pub density: Vec<f32>,
}

/// Ranks `points` (translations, any unit) by the density of their neighbourhood of
/// `radius` (same unit). Non-finite points get density 0 and rank last.
pub fn rank_by_density(points: &[[f64; 3]], radius: f64) -> ModeRanking {
    let n = points.len();
    let r2 = radius * radius;
    let finite: Vec<bool> = points.iter().map(|p| p.iter().all(|v| v.is_finite())).collect();
    let mut count = vec![0usize; n];
    let mut mean_dist = vec![f64::INFINITY; n];
    for i in 0..n {
        if !finite[i] {
            continue;
        }
        let mut c = 0;
        let mut sum = 0.0;
        for j in 0..n {
            if !finite[j] {
                continue;
            }
            let d2: f64 = (0..3).map(|a| (points[i][a] - points[j][a]).powi(2)).sum();
            if d2 <= r2 {
                c += 1;
                sum += d2.sqrt();
            }
        }
        count[i] = c;
        mean_dist[i] = sum / c as f64;
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| {
        count[b].cmp(&count[a]).then(mean_dist[a].total_cmp(&mean_dist[b])).then(a.cmp(&b))
    });
    let density = count.iter().map(|&c| if n == 0 { 0.0 } else { c as f32 / n as f32 }).collect();
    ModeRanking { order, density }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn picks_the_largest_cluster_and_its_centre() {
        let mut pts = vec![];
        // 3 points near (1,0,0), 5 near (0,0,0), 1 outlier.
        for k in 0..3 {
            pts.push([1.0 + 0.01 * k as f64, 0.0, 0.0]);
        }
        for k in [-2.0, -1.0, 0.0, 1.0, 2.0] {
            pts.push([0.01 * k, 0.0, 0.0]);
        }
        pts.push([5.0, 5.0, 5.0]);
        let r = rank_by_density(&pts, 0.05);
        assert_eq!(r.order[0], 5, "the middle of the 5-cluster");
        assert!((r.density[5] - 5.0 / 9.0).abs() < 1e-6);
        assert_eq!(*r.order.last().unwrap(), 8);
        assert!((r.density[8] - 1.0 / 9.0).abs() < 1e-6);
    }

    #[test]
    fn non_finite_rank_last() {
        let pts = vec![[f64::NAN, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.01]];
        let r = rank_by_density(&pts, 0.1);
        assert_eq!(r.order[2], 0);
        assert_eq!(r.density[0], 0.0);
        assert!(rank_by_density(&[], 0.1).order.is_empty());
    }
}
