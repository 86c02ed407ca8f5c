//! [`Wire`]: a payload of `ipc_types` as iceoryx2 carries it.
//!
//! iceoryx2 takes only types that implement its `unsafe` trait `ZeroCopySend`. The payloads
//! live in `ipc_types`, which has no IPC dependency (the pure cores use them), and the orphan
//! rule keeps any other crate from implementing iceoryx2's trait for them. So the transport
//! sends them inside this wrapper, which has exactly the payload's layout and its wire name.

use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use ipc_types::WireType;

/// A [`WireType`] in the form iceoryx2 sends it: the same bytes (`repr(transparent)`), named
/// [`WireType::TYPE_NAME`] in every service's static configuration, as the type's own derive
/// named it before the wire types and the transport were split (so a process of either build
/// agrees with the other on every service's payload type).
#[derive(Debug, Clone, Copy, PartialEq)]
#[repr(transparent)]
pub struct Wire<T: WireType>(pub T);

// SAFETY: iceoryx2 asks of a `ZeroCopySend` type that it be self-contained (no pointers,
// references or handles into one process), have a uniform `#[repr(C)]` layout, and that its
// type name identify that layout. `Wire<T>` is `repr(transparent)` over `T`, so it has `T`'s
// layout. `T: WireType` is sealed in `ipc_types`, implemented only by its `wire_type!` macro,
// which fails to compile unless every field of `T` is a number, an array of numbers or another
// such type (no pointer or reference), the fields lie in declaration order without padding
// over the whole type (the `#[repr(C)]` layout, which every payload also declares), and `T` is
// `Copy + Send + 'static`. `TYPE_NAME` is one distinct `exo::<Type>` per type, kept where the
// type is defined; the services' contracts (`ipc_topics::contract`) compare it together with
// size and alignment on every open.
#[allow(unsafe_code)]
unsafe impl<T: WireType> ZeroCopySend for Wire<T> {
    #[allow(unsafe_code)]
    unsafe fn type_name() -> &'static str {
        T::TYPE_NAME
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2_bb_elementary_traits::type_name::TypeName;

    fn iceoryx2_name<T: TypeName>() -> &'static str {
        // SAFETY: reading a type name has no precondition; iceoryx2 marks the method
        // `unsafe` for implementers, who promise that the name identifies the layout.
        #[allow(unsafe_code)]
        unsafe {
            <T as TypeName>::type_name()
        }
    }

    #[test]
    fn a_wrapped_payload_has_the_payloads_name_size_and_alignment() {
        fn same<T: WireType>() {
            assert_eq!(iceoryx2_name::<Wire<T>>(), T::TYPE_NAME);
            assert_eq!(size_of::<Wire<T>>(), size_of::<T>());
            assert_eq!(align_of::<Wire<T>>(), align_of::<T>());
        }
        same::<ipc_types::Command>();
        same::<ipc_types::SafetyStatus>();
        same::<ipc_types::requests::SimRequest>();
        assert_eq!(iceoryx2_name::<Wire<ipc_types::Command>>(), "exo::Command");
    }
}
