//! What makes a type fit to travel between processes as it lies in memory: [`WireType`], and
//! the compile-time check every payload passes to be one.
//!
//! The transport (`ipc_topics`, `ipc_service::Wire`) hands iceoryx2 only [`WireType`]s, and
//! promises iceoryx2 (an `unsafe` trait there) that they are self-contained plain data of a
//! fixed layout. This crate keeps that promise without `unsafe` and without an IPC dependency:
//! both traits are sealed, so only this crate can mark a type, and it marks one only through
//! [`wire_type!`](crate::wire::wire_type), which fails to compile unless
//!
//! - every field is [`Plain`]: an integer or float (every bit pattern a valid value, so that
//!   nothing another process writes can be an invalid value here), an array of such, or another
//!   wire type — no pointer, reference, `bool`, `char` or enum;
//! - the fields lie in declaration order, each right after the previous one, and fill the whole
//!   type: the `#[repr(C)]` layout without padding, whatever the compiler could have done with
//!   another representation;
//! - the type is `Copy`, `Send`, `Debug` and `'static` (supertraits of [`WireType`]).

use core::fmt::Debug;

pub(crate) mod sealed {
    /// Only this crate implements [`super::Plain`] and [`super::WireType`].
    pub trait Sealed {}
}

/// Plain data: a number, an array of plain data, or a [`WireType`]. Sealed.
pub trait Plain: sealed::Sealed + Copy + Send + 'static {}

/// A type the stack sends between processes, with the name the transport gives it. Sealed:
/// implemented only by [`wire_type!`](crate::wire::wire_type), with its layout checked.
pub trait WireType: Plain + Debug {
    /// The type's name on the wire (`exo::<Type>`): iceoryx2 compares it between every
    /// publisher and subscriber, client and server of a service, so it must never change for
    /// a type whose layout stays the same, and must change when the layout does.
    const TYPE_NAME: &'static str;
}

macro_rules! plain_numbers {
    ($($t:ty),*) => {$(
        impl sealed::Sealed for $t {}
        impl Plain for $t {}
    )*};
}
plain_numbers!(u8, u16, u32, u64, i8, i16, i32, i64, f32, f64);

impl<T: Plain, const N: usize> sealed::Sealed for [T; N] {}
impl<T: Plain, const N: usize> Plain for [T; N] {}

/// Size of a field of type `F`, which must be [`Plain`] (the projection only names the type).
#[doc(hidden)]
pub const fn plain_field_size<S, F: Plain>(_field: fn(&S) -> &F) -> usize {
    core::mem::size_of::<F>()
}

/// Marks `$t` as a [`WireType`] named `$name` after checking at compile time that its fields,
/// all of them listed in declaration order, are [`Plain`] and lie one after the other without
/// padding across the whole type (module documentation).
macro_rules! wire_type {
    ($t:ident = $name:literal { $first:ident $(, $field:ident)* $(,)? }) => {
        impl $crate::wire::sealed::Sealed for $t {}
        impl $crate::wire::Plain for $t {}
        impl $crate::wire::WireType for $t {
            const TYPE_NAME: &'static str = $name;
        }
        const _: () = {
            assert!(core::mem::offset_of!($t, $first) == 0);
            #[allow(unused_mut)]
            let mut end = $crate::wire::plain_field_size(|s: &$t| &s.$first);
            $(
                assert!(
                    core::mem::offset_of!($t, $field) == end,
                    concat!(stringify!($t), ".", stringify!($field), " is not right after the field before it")
                );
                end += $crate::wire::plain_field_size(|s: &$t| &s.$field);
            )*
            assert!(
                end == core::mem::size_of::<$t>(),
                concat!(stringify!($t), ": its listed fields do not fill it (a field missing, or padding)")
            );
        };
    };
}
pub(crate) use wire_type;

#[cfg(test)]
mod tests {
    use super::*;

    fn name_of<T: WireType>() -> &'static str {
        T::TYPE_NAME
    }

    #[test]
    fn every_payload_keeps_its_wire_name() {
        // The names iceoryx2 compares between the processes: a changed name would make a
        // process of this build refuse the services of one built before, and the reverse.
        for (found, expected) in [
            (name_of::<crate::AmpOutputs>(), "exo::AmpOutputs"),
            (name_of::<crate::ClockTick>(), "exo::ClockTick"),
            (name_of::<crate::Command>(), "exo::Command"),
            (
                name_of::<crate::requests::ControllerRequest>(),
                "exo::ControllerRequest",
            ),
            (
                name_of::<crate::requests::ControllerResponse>(),
                "exo::ControllerResponse",
            ),
            (name_of::<crate::Estimate>(), "exo::Estimate"),
            (name_of::<crate::GroundTruth>(), "exo::GroundTruth"),
            (name_of::<crate::Header>(), "exo::Header"),
            (name_of::<crate::HwSensors>(), "exo::HwSensors"),
            (
                name_of::<crate::events::OperatorEvent>(),
                "exo::OperatorEvent",
            ),
            (
                name_of::<crate::requests::OperatorRequest>(),
                "exo::OperatorRequest",
            ),
            (
                name_of::<crate::requests::OperatorResponse>(),
                "exo::OperatorResponse",
            ),
            (name_of::<crate::RawSensors>(), "exo::RawSensors"),
            (
                name_of::<crate::recorder::RecorderStatus>(),
                "exo::RecorderStatus",
            ),
            (name_of::<crate::SafetyOutputs>(), "exo::SafetyOutputs"),
            (name_of::<crate::SafetyStatus>(), "exo::SafetyStatus"),
            (
                name_of::<crate::service_info::ServiceInfo>(),
                "exo::ServiceInfo",
            ),
            (name_of::<crate::requests::SimRequest>(), "exo::SimRequest"),
            (
                name_of::<crate::requests::SimResponse>(),
                "exo::SimResponse",
            ),
            (
                name_of::<crate::events::SupervisorCycle>(),
                "exo::SupervisorCycle",
            ),
            (
                name_of::<crate::tamper::TamperRequest>(),
                "exo::TamperRequest",
            ),
            (
                name_of::<crate::tamper::TamperResponse>(),
                "exo::TamperResponse",
            ),
        ] {
            assert_eq!(found, expected);
        }
    }
}
