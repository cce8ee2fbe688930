//! Code generated from `proto/usip/v1/detector.proto`, and its descriptor set for reflection.

#![allow(missing_docs, clippy::all, clippy::pedantic)]

tonic::include_proto!("usip.v1");

/// The encoded `FileDescriptorSet` of `usip.v1`, for server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/usip_v1_descriptor.bin"));
