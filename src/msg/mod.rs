//! Protobuf messages of the contract (generated from `schemas/` by build.rs)
//! and the MCAP schema records that describe them.

/// Generated `pignav.v1` types.
pub mod pb {
    #![allow(clippy::all, missing_docs)]
    include!(concat!(env!("OUT_DIR"), "/pignav.v1.rs"));
}

pub use pb::{
    Alignment, CurvatureSample, ImuSample, InnovationWindow, MarkerPass, MarkerResidual, NavState,
    OdometerSample, Quaternion, Separation, Vector3,
};

/// Binary FileDescriptorSet of every `pignav.v1` file (imports included).
pub const PIGNAV_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/pignav_descriptor.bin"));

/// An MCAP schema: fully qualified name, encoding and data.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SchemaDef {
    pub name: String,
    pub encoding: &'static str,
    pub data: std::borrow::Cow<'static, [u8]>,
}

/// A protobuf message type that knows its MCAP schema.
pub trait Schema: prost::Message + Default {
    fn schema() -> SchemaDef;
}

macro_rules! pignav_schema {
    ($($t:ident),*) => {$(
        impl Schema for pb::$t {
            fn schema() -> SchemaDef {
                SchemaDef {
                    name: concat!("pignav.v1.", stringify!($t)).to_string(),
                    encoding: "protobuf",
                    data: std::borrow::Cow::Borrowed(PIGNAV_DESCRIPTOR_SET),
                }
            }
        }
    )*};
}
pignav_schema!(
    ImuSample,
    OdometerSample,
    MarkerPass,
    NavState,
    MarkerResidual,
    CurvatureSample,
    Separation,
    InnovationWindow,
    Alignment
);

macro_rules! foxglove_schema {
    ($($t:ident),*) => {$(
        impl Schema for foxglove::messages::$t {
            fn schema() -> SchemaDef {
                let s = <foxglove::messages::$t as foxglove::Encode>::get_schema()
                    .expect("foxglove types always carry a schema");
                SchemaDef { name: s.name, encoding: "protobuf", data: s.data }
            }
        }
    )*};
}
foxglove_schema!(LocationFix, PoseInFrame, GeoJson, Log, FrameTransform);

/// Unit vector helpers between nalgebra and the wire types.
impl From<nalgebra::Vector3<f64>> for Vector3 {
    fn from(v: nalgebra::Vector3<f64>) -> Self {
        Vector3 {
            x: v.x,
            y: v.y,
            z: v.z,
        }
    }
}

impl From<&Vector3> for nalgebra::Vector3<f64> {
    fn from(v: &Vector3) -> Self {
        nalgebra::Vector3::new(v.x, v.y, v.z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn descriptor_set_has_contract_field_numbers() {
        // The contract fixes field numbers; check them in the embedded descriptor
        // rather than trusting the generated code alone.
        let fds = prost_types::FileDescriptorSet::decode(PIGNAV_DESCRIPTOR_SET).unwrap();
        let msg = |name: &str| {
            fds.file
                .iter()
                .flat_map(|f| f.message_type.iter())
                .find(|m| m.name() == name)
                .unwrap_or_else(|| panic!("{name} missing"))
                .clone()
        };
        let field = |m: &prost_types::DescriptorProto, n: &str| {
            m.field.iter().find(|f| f.name() == n).unwrap().number()
        };
        let nav = msg("NavState");
        assert_eq!(field(&nav, "timestamp_ns"), 1);
        assert_eq!(field(&nav, "distance_m"), 10);
        assert_eq!(field(&nav, "attitude_sigma_deg"), 12);
        let imu = msg("ImuSample");
        assert_eq!(field(&imu, "interval_ns"), 2);
        assert_eq!(field(&imu, "temperature_c"), 5);
        let odo = msg("OdometerSample");
        assert_eq!(field(&odo, "ticks"), 2);
        assert_eq!(
            odo.field[1].r#type(),
            prost_types::field_descriptor_proto::Type::Sint64
        );
        assert_eq!(fds.file.len(), 3, "all files, imports included");
    }

    #[test]
    fn foxglove_schema_is_fully_qualified() {
        let s = <foxglove::messages::LocationFix as Schema>::schema();
        assert_eq!(s.name, "foxglove.LocationFix");
        assert!(!s.data.is_empty());
        let _ = NavState::default().encode_to_vec();
    }
}
