//! Domain names spelled once. An enum with `ALL` and `name()` is printed,
//! parsed and stored in JSON through that one name by [`spelled_by_name`],
//! so a command line, a summary and a topic can never spell it differently.

/// Implements `Display`, `FromStr` (whose error lists the known names),
/// serde (as the name) and clap's values for `$type`, from its `ALL` and
/// `name()`; `$what` says what the names name in errors ("model",
/// "baseline"). With `described`, `--help` shows each value's
/// `description()`; `formerly [old => value]` reads names that files written
/// before a value was renamed still hold (they are never written).
macro_rules! spelled_by_name {
    ($type:ty, $what:literal) => {
        $crate::named::spelled_by_name!(@impl $type, $what, |_: &$type| None::<&'static str>, []);
    };
    ($type:ty, $what:literal, described) => {
        $crate::named::spelled_by_name!(@impl $type, $what, |v: &$type| Some(v.description()), []);
    };
    ($type:ty, $what:literal, described, formerly [$($old:literal => $value:expr),+]) => {
        $crate::named::spelled_by_name!(@impl $type, $what, |v: &$type| Some(v.description()), [$($old => $value),+]);
    };
    (@impl $type:ty, $what:literal, $help:expr, [$($old:literal => $value:expr),*]) => {
        impl std::fmt::Display for $type {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }

        impl std::str::FromStr for $type {
            type Err = anyhow::Error;

            fn from_str(name: &str) -> anyhow::Result<Self> {
                if let Some(value) = <$type>::ALL.into_iter().find(|v| v.name() == name) {
                    return Ok(value);
                }
                $(if name == $old {
                    return Ok($value);
                })*
                let known: Vec<&str> = <$type>::ALL.iter().map(|v| v.name()).collect();
                anyhow::bail!("unknown {} {name:?} (known: {})", $what, known.join(", "))
            }
        }

        impl serde::Serialize for $type {
            fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                serializer.serialize_str(self.name())
            }
        }

        impl<'de> serde::Deserialize<'de> for $type {
            fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                let name = <String as serde::Deserialize>::deserialize(deserializer)?;
                name.parse().map_err(serde::de::Error::custom)
            }
        }

        impl clap::ValueEnum for $type {
            fn value_variants<'a>() -> &'a [Self] {
                &<$type>::ALL
            }

            fn to_possible_value(&self) -> Option<clap::builder::PossibleValue> {
                let value = clap::builder::PossibleValue::new(self.name());
                Some(match ($help)(self) {
                    Some(help) => value.help(help),
                    None => value,
                })
            }
        }
    };
}

pub(crate) use spelled_by_name;

#[cfg(test)]
mod tests {
    use crate::eval::{Baseline, Integration};
    use crate::models::ModelKind;
    use std::fmt::Display;
    use std::str::FromStr;

    /// Every name prints, parses and round-trips through JSON as itself.
    fn round_trips<T>(all: &[T], name: fn(&T) -> &'static str)
    where
        T: Copy + PartialEq + std::fmt::Debug + Display + FromStr<Err = anyhow::Error>,
        T: serde::Serialize + serde::de::DeserializeOwned,
    {
        for value in all {
            assert_eq!(value.to_string(), name(value));
            assert_eq!(name(value).parse::<T>().unwrap(), *value);
            let json = serde_json::to_string(value).unwrap();
            assert_eq!(json, format!("\"{}\"", name(value)));
            assert_eq!(serde_json::from_str::<T>(&json).unwrap(), *value);
        }
    }

    #[test]
    fn names_print_parse_and_store_as_themselves() {
        round_trips(&ModelKind::ALL, |k| k.name());
        round_trips(&Baseline::ALL, |b| b.name());
        round_trips(&Integration::ALL, |i| i.name());
        round_trips(&crate::fusion::Fused::ALL, |f| f.name());
        round_trips(&crate::fusion::FilterInit::ALL, |i| i.name());
        round_trips(&crate::fusion::GyroBiasStart::ALL, |g| g.name());
        round_trips(&crate::dataset::Alignment::ALL, |a| a.name());
        round_trips(&crate::dataset::FeatureSet::ALL, |f| f.name());
        round_trips(&crate::dataset::Target::ALL, |t| t.name());
        round_trips(&crate::train::Design::ALL, |d| d.name());
    }

    #[test]
    fn a_former_name_is_read_and_never_written() {
        use crate::train::Design;
        assert_eq!(serde_json::from_str::<Design>("\"linear_residual\"").unwrap(), Design::LinearResidual);
        assert_eq!(serde_json::to_string(&Design::LinearResidual).unwrap(), "\"linear-residual\"");
    }

    #[test]
    fn described_values_carry_their_help() {
        use clap::ValueEnum;
        let help =
            |v: crate::dataset::FeatureSet| v.to_possible_value().unwrap().get_help().map(|h| h.to_string());
        assert_eq!(
            help(crate::dataset::FeatureSet::Raw).as_deref(),
            Some(crate::dataset::FeatureSet::Raw.description())
        );
        assert_eq!(ModelKind::Kan.to_possible_value().unwrap().get_help(), None);
    }

    /// A command-line enum prints as clap parses it.
    fn printed_as_clap_names<T: clap::ValueEnum + Display>() {
        for value in T::value_variants() {
            let clap_name = value.to_possible_value().map(|p| p.get_name().to_string());
            assert_eq!(Some(value.to_string()), clap_name);
        }
    }

    #[test]
    fn command_line_enums_print_as_they_are_parsed() {
        use crate::dataset::{Alignment, FeatureSet, Target};
        printed_as_clap_names::<Alignment>();
        printed_as_clap_names::<FeatureSet>();
        printed_as_clap_names::<Target>();
        printed_as_clap_names::<crate::train::Design>();
        // And every enum spelled by name, through the same macro.
        printed_as_clap_names::<ModelKind>();
        printed_as_clap_names::<Baseline>();
        printed_as_clap_names::<crate::fusion::FilterInit>();
    }

    #[test]
    fn an_unknown_name_is_an_error_listing_the_known_ones() {
        let err = "median".parse::<Baseline>().unwrap_err().to_string();
        assert_eq!(err, "unknown baseline \"median\" (known: zero, mean, dead_reckoning, linear)");
        let err = serde_json::from_str::<Integration>("\"summed\"").unwrap_err().to_string();
        assert!(err.contains("unknown integration mode \"summed\" (known: chained, overlapping)"), "{err}");
    }
}
