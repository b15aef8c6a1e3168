//! The train/test split of oxford.md section 2: four 300 m squares, strict inequalities.

/// Centres `[northing, easting]` (UTM metres) of the four Oxford test regions.
pub const TEST_REGION_CENTRES: [[f64; 2]; 4] = [
    [5_735_712.768_124, 620_084.402_381],
    [5_735_611.299_219, 620_540.270_327],
    [5_735_237.358_209, 620_543.094_379],
    [5_734_749.303_802, 619_932.693_364],
];

/// Half-width of each test square on both axes, metres.
pub const TEST_REGION_HALF_WIDTH_M: f64 = 150.0;

/// True if `(northing, easting)` lies strictly inside one of the four test squares
/// (`c - 150 < northing < c + 150` and the same for easting), as the official
/// `check_in_test_set`.
pub fn in_test_region(northing: f64, easting: f64) -> bool {
    TEST_REGION_CENTRES.iter().any(|&[n, e]| {
        n - TEST_REGION_HALF_WIDTH_M < northing
            && northing < n + TEST_REGION_HALF_WIDTH_M
            && e - TEST_REGION_HALF_WIDTH_M < easting
            && easting < e + TEST_REGION_HALF_WIDTH_M
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boundaries_are_strict() {
        let [n, e] = TEST_REGION_CENTRES[0];
        assert!(in_test_region(n, e));
        assert!(in_test_region(n + 149.999, e - 149.999));
        assert!(!in_test_region(n - 150.0, e));
        assert!(!in_test_region(n, e + 150.0));
        let [n4, e4] = TEST_REGION_CENTRES[3];
        assert!(in_test_region(n4 - 100.0, e4 + 100.0));
        assert!(!in_test_region(5_735_000.0, 621_000.0));
    }
}
