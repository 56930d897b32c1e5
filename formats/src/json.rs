//! JSON helpers for numbers that may be NaN or infinite (a loss not measured, the confidence
//! interval of one trial): serde_json writes them as `null`, and these read `null` back as NaN, so
//! stored step outputs and reports load again.

use serde::{Deserialize, Deserializer};

/// Reads a number, or `null` as NaN.
pub fn f64_or_nan<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

#[cfg(test)]
mod tests {
    #[derive(serde::Serialize, serde::Deserialize)]
    struct X {
        #[serde(deserialize_with = "super::f64_or_nan")]
        v: f64,
    }

    #[test]
    fn nan_and_infinity_round_trip_as_nan() {
        for v in [f64::NAN, f64::INFINITY] {
            let text = serde_json::to_string(&X { v }).unwrap();
            assert_eq!(text, r#"{"v":null}"#);
            assert!(serde_json::from_str::<X>(&text).unwrap().v.is_nan());
        }
        assert_eq!(serde_json::from_str::<X>(r#"{"v":2.5}"#).unwrap().v, 2.5);
    }
}
