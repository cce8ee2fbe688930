//! The services' protobuf codec: prost's, with buffers a scan fits in from the start.
//! - Receiving: tonic reserves a message's whole length again once its header is read, so a
//!   2 MB scan that arrived in one frame was copied a second time into a buffer of twice its size.
//! - Sending: growing from tonic's 8 KiB copied a client's scan a second time (12% of the load
//!   generator's samples).

use std::marker::PhantomData;

use tonic::codec::{BufferSettings, Codec};
use tonic_prost::{ProstCodec, ProstDecoder, ProstEncoder};

/// Room a call's receive buffer starts with: two of the server's largest frames, so a message
/// that came in one frame never moves. Pages are only taken as bytes arrive.
const RECEIVE_BUFFER_BYTES: usize = 2 * super::grpc::MAX_FRAME_BYTES as usize;

/// Room a call's send buffer starts with: one frame's worth, so a scan encodes in place.
const SEND_BUFFER_BYTES: usize = super::grpc::MAX_FRAME_BYTES as usize;

/// tonic's default yield threshold: the encoder hands on its buffer past 32 KiB.
const YIELD_THRESHOLD_BYTES: usize = 32 << 10;

/// The generated clients and servers use this codec (build.rs substitutes it for
/// `tonic_prost::ProstCodec`, whose builder option for it tonic-prost-build 0.14 keeps private).
#[derive(Debug, Clone, Copy)]
pub struct ScanCodec<T, U>(PhantomData<(T, U)>);

impl<T, U> Default for ScanCodec<T, U> {
    fn default() -> Self {
        Self(PhantomData)
    }
}

impl<T, U> Codec for ScanCodec<T, U>
where
    T: prost::Message + Send + 'static,
    U: prost::Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = ProstDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstCodec::<T, U>::raw_encoder(BufferSettings::new(
            SEND_BUFFER_BYTES,
            YIELD_THRESHOLD_BYTES,
        ))
    }

    fn decoder(&mut self) -> Self::Decoder {
        ProstCodec::<T, U>::raw_decoder(BufferSettings::new(
            RECEIVE_BUFFER_BYTES,
            YIELD_THRESHOLD_BYTES,
        ))
    }
}
