//! Ordering repair for one stream: EuRoC files are meant to be sorted, but a
//! recording that is not must still convert, with the repair reported.

/// What sorting one stream changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct OrderRepair {
    /// Samples stamped earlier than some sample before them in the file.
    pub reordered: usize,
    /// Samples whose stamp equals an earlier one's; the first in file order is kept.
    pub duplicates_dropped: usize,
}

/// Sorts `samples` by timestamp and drops repeated stamps, keeping the first
/// occurrence in file order (the sort is stable). Already strictly increasing
/// input, the normal case, is left untouched after one linear scan.
pub(crate) fn sort_and_dedupe<T>(samples: &mut Vec<T>, t_ns: impl Fn(&T) -> i64) -> OrderRepair {
    let mut repair = OrderRepair::default();
    let mut latest: Option<i64> = None;
    let mut strictly_increasing = true;
    for sample in samples.iter() {
        let t = t_ns(sample);
        if let Some(latest_t) = latest {
            if t <= latest_t {
                strictly_increasing = false;
                if t < latest_t {
                    repair.reordered += 1;
                }
            }
        }
        latest = Some(latest.map_or(t, |l| l.max(t)));
    }
    if strictly_increasing {
        return repair;
    }
    samples.sort_by_key(|s| t_ns(s));
    let before = samples.len();
    samples.dedup_by_key(|s| t_ns(s));
    repair.duplicates_dropped = before - samples.len();
    repair
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sorted_input_is_untouched() {
        let mut v = vec![(1, 'a'), (2, 'b'), (5, 'c')];
        assert_eq!(sort_and_dedupe(&mut v, |s| s.0), OrderRepair::default());
        assert_eq!(v, vec![(1, 'a'), (2, 'b'), (5, 'c')]);
    }

    #[test]
    fn out_of_order_and_repeated_stamps_are_sorted_keeping_the_first() {
        let mut v = vec![(3, 'a'), (1, 'b'), (3, 'c'), (2, 'd'), (1, 'e')];
        let repair = sort_and_dedupe(&mut v, |s| s.0);
        assert_eq!(v, vec![(1, 'b'), (2, 'd'), (3, 'a')]);
        assert_eq!(repair, OrderRepair { reordered: 3, duplicates_dropped: 2 });
    }
}
