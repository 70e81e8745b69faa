//! Items sorted into numbered bins by a counting sort: what the backbone's neighbour
//! search ([`super::backbone::knn`]) and refinement's columns ([`super::refine::grid`])
//! build their cells with.

/// `items` (a bin below `bins` and an item each) sorted by bin, keeping their order
/// within a bin: the bins' bounds (bin `b`'s items are `order[starts[b]..starts[b +
/// 1]]`, `bins + 1` bounds) and the items in that order.
pub fn counting_sort(bins: usize, items: &[(u32, u32)]) -> (Vec<u32>, Vec<u32>) {
    let mut starts = vec![0u32; bins + 1];
    for &(b, _) in items {
        starts[b as usize + 1] += 1;
    }
    for b in 1..starts.len() {
        starts[b] += starts[b - 1];
    }
    let mut next = starts.clone();
    let mut order = vec![0u32; items.len()];
    for &(b, item) in items {
        let slot = &mut next[b as usize];
        order[*slot as usize] = item;
        *slot += 1;
    }
    (starts, order)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn items_come_out_by_bin_in_their_order_within_each() {
        let items = [(2, 10), (0, 11), (2, 12), (3, 13), (0, 14)];
        let (starts, order) = counting_sort(4, &items);
        assert_eq!(starts, vec![0, 2, 2, 4, 5]);
        assert_eq!(order, vec![11, 14, 10, 12, 13]);
        assert_eq!(counting_sort(2, &[]), (vec![0, 0, 0], vec![]));
    }
}
