#pragma once
// ISO-TP by the Linux kernel's can-isotp: a Transport over socket(PF_CAN, SOCK_DGRAM, CAN_ISOTP)
// driven by Boost.Asio, configured like the project's IsoTpTransport (the same IsoTpConfig: ids,
// CAN FD link layer with tx_dl and BRS, padding, BS/STmin announced as receiver), so either end
// of a link can use either implementation (`--isotp kernel|qlio` of the daemons and qlio-isotp).

#include <boost/asio/io_context.hpp>
#include <memory>
#include <string>

#include "link/isotp.hpp"
#include "link/transport.hpp"

namespace qlio::link {

struct KernelIsoTpConfig {
  std::string interface_name = "can0";
  /// ids (tx_id: our data and FC frames; rx_id: the peer's), fd + tx_dl + brs (CAN_ISOTP_LL_OPTS:
  /// mtu 72), padding (CAN_ISOTP_TX_PADDING with that byte; the kernel pads CAN FD frames to a
  /// valid length with 0xCC regardless), block_size and st_min_us (CAN_ISOTP_RECV_FC),
  /// max_message_bytes (refused above it before the kernel sees them; can-isotp's own limit is
  /// 8200 bytes on Linux 6.1). The N_Bs / N_Cr timeouts are the kernel's (1 s).
  IsoTpConfig isotp{};
};

/// Sends complete when the kernel's transmitter is idle again (the socket is writable: its last
/// frame left, or it failed). Stats: messages and payload from the socket; frames and wire bytes
/// from what crossed the interface, counted by a raw CAN socket filtered to our tx id (sent) and
/// rx id (received). Kernel errors map to LinkErrc: ECOMM kTimeoutBs, EMSGSIZE kOverflow (a
/// send's), ETIMEDOUT kTimeoutCr and EILSEQ kWrongSequence (a reception's, counted and skipped).
/// Not thread safe: use it from the io_context's thread.
class KernelIsoTpTransport final : public Transport {
 public:
  /// Opens and binds the socket. Throws std::invalid_argument for an invalid config,
  /// std::system_error (LinkErrc::kDeviceError) naming the interface: "vcan0: kernel has no
  /// can-isotp (modprobe can-isotp)" (EPROTONOSUPPORT), "can0: cannot open a CAN socket: Address
  /// family not supported by protocol (is the can kernel module loaded?)", unknown interfaces,
  /// an FD config on an interface without the CAN FD MTU.
  KernelIsoTpTransport(boost::asio::io_context& io, KernelIsoTpConfig config);
  ~KernelIsoTpTransport() override;  ///< close()
  KernelIsoTpTransport(const KernelIsoTpTransport&) = delete;
  KernelIsoTpTransport& operator=(const KernelIsoTpTransport&) = delete;

  void async_send(Bytes message, SendHandler handler) override;
  void async_receive(ReceiveHandler handler) override;
  void close() override;
  TransportStats stats() const override;
  /// e.g. "kernel-isotp:vcan0 tx=0x7E0 rx=0x7E8 fd tx_dl=64"
  std::string describe() const override;

  class Impl;  ///< shared with the handlers it starts

 private:
  std::shared_ptr<Impl> impl_;
};

/// What socket(PF_CAN, SOCK_DGRAM, CAN_ISOTP) failing with os_errno means, for the interface:
/// the message of KernelIsoTpTransport's constructor.
std::string kernel_isotp_socket_error(const std::string& interface_name, int os_errno);

}  // namespace qlio::link
