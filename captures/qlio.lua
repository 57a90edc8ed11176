-- qlio.lua: Wireshark dissector for QLIO messages (protocol/README.md) and for the QLIO link
-- captures of UART frames and SPI transfers (docs/captures.md).
--
--   tshark -X lua_script:captures/qlio.lua -r uart.pcapng
--   tshark -X lua_script:captures/qlio.lua -r can.pcap -o iso15765.can.ids:0x7E0,0x7E8 \
--          -d iso15765.subdissector,qlio
--
-- Registrations:
--   * "qlio" in the ISO-TP Decode As table iso15765.subdissector (reassembled ISO-TP payloads;
--     in Wireshark: Decode As... -> ISO15765 next level dissector -> QLIO);
--   * "qlio_link" on wtap_encap USER0 (UART frames) and USER1 (SPI transfers), replacing the
--     generic user_dlt dissector for those two link types.
--
-- MEASUREMENTS bodies need the quantizer widths (l_p, l_n, l_z) and the encoding. They come from
-- the latest HANDSHAKE seen earlier in the capture, else from this dissector's preferences.

-- The UART framing (link/uart_framing.hpp): frame = COBS(payload || CRC-32C(payload)) || 0x00.
-- The byte order of the appended CRC-32C; change here if the framing changes.
local kCrcLittleEndian = true
local kCrcBytes = 4
local kHeaderBytes = 8
local kPoseBytes = 56
local kProtocolVersion = 7
local kMaxMotionSamples = 16
local kMotionSampleBytes = 28
local kFloatMeasurementBytes = 28
local kMaxGammaZeros = 20
local kLinkHeaderBytes = 8
local kLinkKindUart = 1
local kLinkKindSpi = 2
-- The SPI transfer format (link/spi_framing.hpp): per side, status, seq, u16 LE length, CRC-32C LE
-- over bytes 0-3 and the payload, payload, zero padding.
local kSpiHeaderBytes = 8
local kSpiValid, kSpiStart, kSpiEnd, kSpiPending, kSpiReserved = 0x01, 0x02, 0x04, 0x08, 0xF0

local qlio = Proto("qlio", "QLIO co-processor/host protocol")
local qlio_link = Proto("qlio_link", "QLIO link capture (UART frame / SPI transfer)")

local message_types = {
  [1] = "HANDSHAKE", [2] = "POSE_REQUEST", [3] = "POSE_RESPONSE", [4] = "MEASUREMENTS",
  [5] = "STATE_UPDATE", [6] = "HEARTBEAT", [7] = "SCAN_DATA", [8] = "END",
}
local rq_modes = { [0] = "kNormal", [1] = "kResidualVector" }
local encodings = { [0] = "kQuantized", [1] = "kFloat32" }
local scan_codecs = { [0] = "kFloat32", [1] = "kInt8MinMax", [2] = "kDraco" }
local link_kinds = { [kLinkKindUart] = "UART", [kLinkKindSpi] = "SPI" }
local directions = { [0] = "co-processor -> host", [1] = "host -> co-processor" }

-- ---- Fields ----

local F = {
  version = ProtoField.uint8("qlio.version", "Version"),
  type = ProtoField.uint8("qlio.type", "Type", base.DEC, message_types),
  seq = ProtoField.uint16("qlio.seq", "Sequence"),
  scan_id = ProtoField.uint32("qlio.scan_id", "Scan id"),
  l_p = ProtoField.uint8("qlio.handshake.l_p", "l_p (bits per point coordinate)"),
  l_n = ProtoField.uint8("qlio.handshake.l_n", "l_n (bits per rQ axis)"),
  l_z = ProtoField.uint8("qlio.handshake.l_z", "l_z (bits per residual)"),
  r_max_m = ProtoField.double("qlio.handshake.r_max_m", "r_max [m]"),
  r_thr_m = ProtoField.double("qlio.handshake.r_thr_m", "r_thr [m]"),
  r_gate_m = ProtoField.double("qlio.handshake.r_gate_m", "r_gate [m] (0: r_thr)"),
  mode = ProtoField.uint8("qlio.handshake.mode", "rQ mode", base.DEC, rq_modes),
  encoding = ProtoField.uint8("qlio.handshake.encoding", "Measurement encoding", base.DEC,
                              encodings),
  dither = ProtoField.uint8("qlio.handshake.dither", "Residual dither (0 none, 1 subtractive)"),
  coprocessor_session = ProtoField.uint32("qlio.handshake.coprocessor_session",
                                          "Co-processor session", base.HEX),
  host_session = ProtoField.uint32("qlio.handshake.host_session",
                                   "Host session (0: the co-processor's HANDSHAKE)", base.HEX),
  extrinsic = ProtoField.double("qlio.handshake.T_body_lidar", "T_body_lidar entry"),
  data_fingerprint = ProtoField.uint64("qlio.handshake.data_fingerprint",
                                       "Data fingerprint (0: none to compare)", base.HEX),
  scans_replayed = ProtoField.uint32("qlio.end.scans_replayed", "Scans replayed"),
  scans_fused = ProtoField.uint32("qlio.end.scans_fused", "Scans fused"),
  t_k = ProtoField.int64("qlio.t_k", "t_k [ns]"),
  t_prev = ProtoField.int64("qlio.t_prev", "t_prev [ns]"),
  t = ProtoField.int64("qlio.t", "t [ns]"),
  q_w = ProtoField.double("qlio.pose.q_w", "q_w"),
  q_x = ProtoField.double("qlio.pose.q_x", "q_x"),
  q_y = ProtoField.double("qlio.pose.q_y", "q_y"),
  q_z = ProtoField.double("qlio.pose.q_z", "q_z"),
  t_x = ProtoField.double("qlio.pose.t_x", "t_x [m]"),
  t_y = ProtoField.double("qlio.pose.t_y", "t_y [m]"),
  t_z = ProtoField.double("qlio.pose.t_z", "t_z [m]"),
  motion_count = ProtoField.uint8("qlio.motion.count", "Motion sample count M"),
  motion_before_us = ProtoField.uint32("qlio.motion.before_us", "Before t_k [us]"),
  motion_rx = ProtoField.float("qlio.motion.r_x", "rotation vector x [rad]"),
  motion_ry = ProtoField.float("qlio.motion.r_y", "rotation vector y [rad]"),
  motion_rz = ProtoField.float("qlio.motion.r_z", "rotation vector z [rad]"),
  motion_tx = ProtoField.float("qlio.motion.t_x", "translation x [m]"),
  motion_ty = ProtoField.float("qlio.motion.t_y", "translation y [m]"),
  motion_tz = ProtoField.float("qlio.motion.t_z", "translation z [m]"),
  prior_flag = ProtoField.uint8("qlio.prior.present", "Prior spread present"),
  prior_entry = ProtoField.float("qlio.prior.l", "Cholesky factor entry L(i, j)"),
  meas_encoding = ProtoField.uint8("qlio.meas.encoding", "Encoding used", base.DEC, encodings),
  meas_params_frame = ProtoField.framenum("qlio.meas.params_frame", "Parameters from HANDSHAKE in"),
  group_count = ProtoField.uint16("qlio.meas.group_count", "Group count G"),
  stream_bits = ProtoField.uint32("qlio.meas.stream_bits", "Group stream bits (before padding)"),
  padding_bits = ProtoField.uint8("qlio.meas.padding_bits", "Padding bits"),
  measurements = ProtoField.uint32("qlio.meas.measurements", "Measurements"),
  group_key = ProtoField.uint32("qlio.meas.group.key", "Key", base.HEX),
  group_members = ProtoField.uint32("qlio.meas.group.members", "Members"),
  member_z = ProtoField.uint32("qlio.meas.member.z_code", "z_code"),
  member_px = ProtoField.uint32("qlio.meas.member.p_x_code", "p_code x"),
  member_py = ProtoField.uint32("qlio.meas.member.p_y_code", "p_code y"),
  member_pz = ProtoField.uint32("qlio.meas.member.p_z_code", "p_code z"),
  float_count = ProtoField.uint32("qlio.meas.count", "Float measurement count N"),
  p_x = ProtoField.float("qlio.meas.p_x", "p_lidar x [m]"),
  p_y = ProtoField.float("qlio.meas.p_y", "p_lidar y [m]"),
  p_z = ProtoField.float("qlio.meas.p_z", "p_lidar z [m]"),
  n_x = ProtoField.float("qlio.meas.n_x", "normal_world x"),
  n_y = ProtoField.float("qlio.meas.n_y", "normal_world y"),
  n_z = ProtoField.float("qlio.meas.n_z", "normal_world z"),
  residual = ProtoField.float("qlio.meas.residual_m", "residual [m]"),
  scan_start = ProtoField.int64("qlio.scan.start", "start [ns]"),
  scan_end = ProtoField.int64("qlio.scan.end", "end [ns]"),
  scan_codec = ProtoField.uint8("qlio.scan.codec", "Codec", base.DEC, scan_codecs),
  scan_length = ProtoField.uint32("qlio.scan.payload_length", "Payload length"),
  scan_payload = ProtoField.bytes("qlio.scan.payload", "Payload"),
  trailing = ProtoField.bytes("qlio.trailing", "Trailing bytes"),
}
qlio.fields = {}
for _, field in pairs(F) do table.insert(qlio.fields, field) end

local E = {
  truncated = ProtoExpert.new("qlio.truncated", "Message truncated", expert.group.MALFORMED,
                              expert.severity.ERROR),
  trailing = ProtoExpert.new("qlio.trailing_bytes", "Trailing bytes after the message",
                             expert.group.MALFORMED, expert.severity.ERROR),
  invalid = ProtoExpert.new("qlio.invalid", "Invalid value", expert.group.MALFORMED,
                            expert.severity.ERROR),
}
qlio.experts = { E.truncated, E.trailing, E.invalid }

local L = {
  version = ProtoField.uint8("qlio_link.version", "Pseudo-header version"),
  kind = ProtoField.uint8("qlio_link.kind", "Link", base.DEC, link_kinds),
  direction = ProtoField.uint8("qlio_link.direction", "Direction", base.DEC, directions),
  flags = ProtoField.uint8("qlio_link.flags", "Flags", base.HEX),
  flag_crc_ok = ProtoField.bool("qlio_link.flags.crc_ok", "CRC ok (as recorded)", 8, nil, 0x01),
  flag_altered = ProtoField.bool("qlio_link.flags.altered", "Altered by the link emulator", 8, nil,
                                 0x02),
  length = ProtoField.uint32("qlio_link.length", "Length"),
  wire = ProtoField.bytes("qlio_link.wire", "Wire bytes"),
  mosi = ProtoField.bytes("qlio_link.mosi", "MOSI"),
  miso = ProtoField.bytes("qlio_link.miso", "MISO"),
  payload_length = ProtoField.uint32("qlio_link.payload_length", "Payload length (COBS-decoded, CRC removed)"),
  crc = ProtoField.uint32("qlio_link.crc", "CRC-32C (received)", base.HEX),
  crc_computed = ProtoField.uint32("qlio_link.crc_computed", "CRC-32C (computed)", base.HEX),
  crc_valid = ProtoField.bool("qlio_link.crc_valid", "CRC-32C matches"),
  spi_side = ProtoField.string("qlio_link.spi.side", "SPI side"),
  spi_status = ProtoField.uint8("qlio_link.spi.status", "Status", base.HEX),
  spi_valid = ProtoField.bool("qlio_link.spi.valid", "VALID (a segment follows)", 8, nil, kSpiValid),
  spi_start = ProtoField.bool("qlio_link.spi.start", "START (first segment)", 8, nil, kSpiStart),
  spi_end = ProtoField.bool("qlio_link.spi.end", "END (last segment)", 8, nil, kSpiEnd),
  spi_pending = ProtoField.bool("qlio_link.spi.pending", "PENDING (data ready)", 8, nil,
                                kSpiPending),
  spi_seq = ProtoField.uint8("qlio_link.spi.seq", "Segment sequence"),
  spi_length = ProtoField.uint16("qlio_link.spi.length", "Segment payload length"),
  spi_crc = ProtoField.uint32("qlio_link.spi.crc", "CRC-32C (received)", base.HEX),
  spi_crc_valid = ProtoField.bool("qlio_link.spi.crc_valid", "CRC-32C matches"),
  spi_segment = ProtoField.bytes("qlio_link.spi.segment", "Segment payload"),
  spi_message_length = ProtoField.uint32("qlio_link.spi.message_length",
                                         "Reassembled message length"),
  spi_message_segments = ProtoField.uint32("qlio_link.spi.message_segments",
                                           "Segments of the message"),
}
qlio_link.fields = {}
for _, field in pairs(L) do table.insert(qlio_link.fields, field) end

local LE = {
  bad_header = ProtoExpert.new("qlio_link.bad_header", "Bad link pseudo-header",
                               expert.group.MALFORMED, expert.severity.ERROR),
  bad_cobs = ProtoExpert.new("qlio_link.bad_cobs", "Invalid COBS frame", expert.group.MALFORMED,
                             expert.severity.ERROR),
  no_delimiter = ProtoExpert.new("qlio_link.no_delimiter", "UART frame without the 0x00 delimiter",
                                 expert.group.MALFORMED, expert.severity.WARN),
  crc_mismatch = ProtoExpert.new("qlio_link.crc_mismatch", "CRC-32C mismatch",
                                 expert.group.CHECKSUM, expert.severity.ERROR),
}
LE.bad_segment = ProtoExpert.new("qlio_link.spi.bad_segment", "Invalid SPI segment",
                                 expert.group.MALFORMED, expert.severity.ERROR)
LE.segment_dropped = ProtoExpert.new("qlio_link.spi.dropped", "SPI segment not reassembled",
                                     expert.group.SEQUENCE, expert.severity.WARN)
qlio_link.experts = { LE.bad_header, LE.bad_cobs, LE.no_delimiter, LE.crc_mismatch,
                      LE.bad_segment, LE.segment_dropped }

-- ---- Preferences (MEASUREMENTS parameters when no HANDSHAKE precedes) ----

qlio.prefs.l_p = Pref.uint("l_p", 12, "Bits per point coordinate (no HANDSHAKE seen)")
qlio.prefs.l_n = Pref.uint("l_n", 3, "Bits per rQ axis (no HANDSHAKE seen)")
qlio.prefs.l_z = Pref.uint("l_z", 2, "Bits per residual (no HANDSHAKE seen)")
qlio.prefs.float32 = Pref.bool("float32", false, "MEASUREMENTS use the float32 encoding (no HANDSHAKE seen)")
qlio.prefs.use_handshake = Pref.bool("use_handshake", true, "Take the parameters from the latest earlier HANDSHAKE")
qlio.prefs.show_members = Pref.bool("show_members", false, "Show every MEASUREMENTS member's codes")

-- HANDSHAKE parameters by frame number, for the MEASUREMENTS that follow.
local handshakes = {}
function qlio.init() handshakes = {} end

local function params_for(frame_number)
  local best, best_frame = nil, nil
  if qlio.prefs.use_handshake then
    for frame, params in pairs(handshakes) do
      if frame < frame_number and (best_frame == nil or frame > best_frame) then
        best, best_frame = params, frame
      end
    end
  end
  if best then return best, best_frame end
  return { l_p = qlio.prefs.l_p, l_n = qlio.prefs.l_n, l_z = qlio.prefs.l_z,
           encoding = qlio.prefs.float32 and 1 or 0 }, nil
end

-- ---- Helpers ----

-- Adds the truncation expert and returns false when `need` bytes from `offset` are not present.
local function have(tvb, tree, offset, need, what)
  if tvb:len() - offset >= need then return true end
  tree:add_proto_expert_info(E.truncated, "truncated in " .. what)
  return false
end

local function add_pose(tvb, tree, offset, label)
  if not have(tvb, tree, offset, kPoseBytes, label) then return nil end
  local sub = tree:add(qlio, tvb(offset, kPoseBytes), label)
  local names = { F.q_w, F.q_x, F.q_y, F.q_z, F.t_x, F.t_y, F.t_z }
  for i, field in ipairs(names) do sub:add(field, tvb(offset + 8 * (i - 1), 8)) end
  return offset + kPoseBytes
end

-- MSB-first bit reader over a Lua string of bytes.
local BitReader = {}
BitReader.__index = BitReader

function BitReader.new(bytes)
  return setmetatable({ bytes = bytes, pos = 0, total = #bytes * 8 }, BitReader)
end

function BitReader:left() return self.total - self.pos end

function BitReader:read(n)
  local value = 0
  for _ = 1, n do
    local byte = self.bytes:byte(math.floor(self.pos / 8) + 1)
    local bit = math.floor(byte / 2 ^ (7 - self.pos % 8)) % 2
    value = value * 2 + bit
    self.pos = self.pos + 1
  end
  return value
end

-- Elias gamma: floor(log2 n) zeros, then n in binary. Returns n, or nil and the reason.
function BitReader:read_gamma()
  local zeros = 0
  while true do
    if self:left() < 1 then return nil, "truncated in the member count" end
    if self:read(1) == 1 then break end
    zeros = zeros + 1
    if zeros == kMaxGammaZeros then return nil, "member count prefix of 20 zeros" end
  end
  if self:left() < zeros then return nil, "truncated in the member count" end
  return 2 ^ zeros + self:read(zeros), nil
end

-- The byte range of the stream's bits [from_bit, to_bit).
local function bit_range(tvb, stream_offset, from_bit, to_bit)
  local first = math.floor(from_bit / 8)
  local last = math.ceil(to_bit / 8)
  return tvb(stream_offset + first, math.max(last - first, 1))
end

-- ---- Bodies ----

-- Whether the 3x3 block of a row-major [R | t] (m[0..11]) is a rotation: R^T R = I and det R = 1
-- within 1e-6, as the decoder's kRotationTolerance; false for NaN or infinite entries.
local function is_rotation(m)
  local function r(i, j) return m[4 * i + j] end
  for j = 0, 2 do
    for k = 0, 2 do
      local dot = 0
      for i = 0, 2 do dot = dot + r(i, j) * r(i, k) end
      local want = (j == k) and 1 or 0
      if not (math.abs(dot - want) <= 1e-6) then return false end
    end
  end
  local det = r(0, 0) * (r(1, 1) * r(2, 2) - r(1, 2) * r(2, 1)) -
              r(0, 1) * (r(1, 0) * r(2, 2) - r(1, 2) * r(2, 0)) +
              r(0, 2) * (r(1, 0) * r(2, 1) - r(1, 1) * r(2, 0))
  return math.abs(det - 1) <= 1e-6
end

-- HANDSHAKE: the quantizer (30 bytes), the two sessions (2 x u32), T_body_lidar (12 x f64,
-- row-major [R | t]), the replayed data's fingerprint (u64).
local kHandshakeBytes = 30 + 8 + 96 + 8
local function dissect_handshake(tvb, pinfo, tree, offset)
  if not have(tvb, tree, offset, kHandshakeBytes, "HANDSHAKE") then return nil end
  tree:add(F.l_p, tvb(offset, 1))
  tree:add(F.l_n, tvb(offset + 1, 1))
  tree:add(F.l_z, tvb(offset + 2, 1))
  tree:add(F.r_max_m, tvb(offset + 3, 8))
  tree:add(F.r_thr_m, tvb(offset + 11, 8))
  tree:add(F.r_gate_m, tvb(offset + 19, 8))
  tree:add(F.mode, tvb(offset + 27, 1))
  tree:add(F.encoding, tvb(offset + 28, 1))
  tree:add(F.dither, tvb(offset + 29, 1))
  tree:add(F.coprocessor_session, tvb(offset + 30, 4))
  tree:add(F.host_session, tvb(offset + 34, 4))
  local extrinsic = tree:add(qlio, tvb(offset + 38, 96), "T_body_lidar [R | t], row-major")
  local m = {}
  for i = 0, 11 do
    extrinsic:add(F.extrinsic, tvb(offset + 38 + 8 * i, 8))
    m[i] = tvb(offset + 38 + 8 * i, 8):float()
  end
  if not is_rotation(m) then
    extrinsic:add_proto_expert_info(E.invalid,
                                    "T_body_lidar rotation is not orthonormal with det +1")
  end
  tree:add(F.data_fingerprint, tvb(offset + 134, 8))
  local params = { l_p = tvb(offset, 1):uint(), l_n = tvb(offset + 1, 1):uint(),
                   l_z = tvb(offset + 2, 1):uint(), encoding = tvb(offset + 28, 1):uint() }
  local valid = params.l_p >= 1 and params.l_p <= 16 and params.l_n >= 1 and params.l_n <= 8 and
                params.l_z >= 1 and params.l_z <= 8 and params.encoding <= 1 and
                tvb(offset + 29, 1):uint() <= 1
  if valid then
    handshakes[pinfo.number] = params
  else
    tree:add_proto_expert_info(E.invalid, "HANDSHAKE parameters out of range")
  end
  return offset + kHandshakeBytes
end

local function dissect_end(tvb, _, tree, offset)
  if not have(tvb, tree, offset, 8, "END") then return nil end
  tree:add(F.scans_replayed, tvb(offset, 4))
  tree:add(F.scans_fused, tvb(offset + 4, 4))
  local replayed, fused = tvb(offset, 4):uint(), tvb(offset + 4, 4):uint()
  if fused > replayed then
    tree:add_proto_expert_info(E.invalid,
                               string.format("%d scans fused of %d replayed", fused, replayed))
  end
  return offset + 8
end

local function dissect_stamp_body(field, name)
  return function(tvb, _, tree, offset)
    if not have(tvb, tree, offset, 8, name) then return nil end
    tree:add(field, tvb(offset, 8))
    return offset + 8
  end
end

-- The optional prior spread: a flag, then the 21 lower entries of the Cholesky factor L of the
-- prior's [dp, dtheta] covariance, row by row (f32); the diagonal must be positive.
local function dissect_prior(tvb, tree, offset)
  if not have(tvb, tree, offset, 1, "POSE_RESPONSE prior flag") then return nil end
  local present = tvb(offset, 1):uint()
  tree:add(F.prior_flag, tvb(offset, 1))
  offset = offset + 1
  if present == 0 then return offset end
  if present ~= 1 then
    tree:add_proto_expert_info(E.invalid, string.format("prior flag %d is not 0 or 1", present))
    return nil
  end
  if not have(tvb, tree, offset, 84, "prior_pose_sqrt_cov") then return nil end
  local prior = tree:add(tvb(offset, 84), "Prior pose covariance factor L (P = L L^T)")
  for i = 0, 5 do
    for j = 0, i do
      local item = prior:add(F.prior_entry, tvb(offset, 4))
      item:append_text(string.format(" (%d, %d)", i, j))
      if i == j and not (tvb(offset, 4):float() > 0) then
        item:add_proto_expert_info(E.invalid,
                                   string.format("prior_pose_sqrt_cov diagonal %d is not positive", i))
      end
      offset = offset + 4
    end
  end
  return offset
end

local function dissect_pose_response(tvb, _, tree, offset)
  if not have(tvb, tree, offset, 16, "POSE_RESPONSE stamps") then return nil end
  tree:add(F.t_k, tvb(offset, 8))
  tree:add(F.t_prev, tvb(offset + 8, 8))
  offset = add_pose(tvb, tree, offset + 16, "T_prev_k")
  if offset == nil then return nil end
  offset = add_pose(tvb, tree, offset, "T_world_body_prev")
  if offset == nil or not have(tvb, tree, offset, 1, "POSE_RESPONSE motion count") then
    return nil
  end
  local count = tvb(offset, 1):uint()
  tree:add(F.motion_count, tvb(offset, 1))
  offset = offset + 1
  if count > kMaxMotionSamples then
    tree:add_proto_expert_info(E.invalid, string.format("%d motion samples exceed %d", count,
                                                        kMaxMotionSamples))
    return nil
  end
  local fields = { F.motion_rx, F.motion_ry, F.motion_rz, F.motion_tx, F.motion_ty, F.motion_tz }
  for i = 0, count - 1 do
    if not have(tvb, tree, offset, kMotionSampleBytes, string.format("motion sample %d", i)) then
      return nil
    end
    local sample = tree:add(tvb(offset, kMotionSampleBytes), string.format(
      "Motion sample %d: %d us before t_k", i, tvb(offset, 4):uint()))
    sample:add(F.motion_before_us, tvb(offset, 4))
    for k, field in ipairs(fields) do sample:add(field, tvb(offset + 4 * k, 4)) end
    offset = offset + kMotionSampleBytes
  end
  return dissect_prior(tvb, tree, offset)
end

local function dissect_state_update(tvb, _, tree, offset)
  if not have(tvb, tree, offset, 8, "STATE_UPDATE t_k") then return nil end
  tree:add(F.t_k, tvb(offset, 8))
  return add_pose(tvb, tree, offset + 8, "T_world_body")
end

local function add_members(reader, group_tree, tvb, stream_offset, params, count)
  for m = 0, count - 1 do
    local start = reader.pos
    local z = reader:read(params.l_z)
    local px, py, pz = reader:read(params.l_p), reader:read(params.l_p), reader:read(params.l_p)
    local range = bit_range(tvb, stream_offset, start, reader.pos)
    local sub = group_tree:add(qlio, range, string.format("Member %d: z %d, p (%d, %d, %d)", m,
                                                           z, px, py, pz))
    sub:add(F.member_z, range, z)
    sub:add(F.member_px, range, px)
    sub:add(F.member_py, range, py)
    sub:add(F.member_pz, range, pz)
  end
end

-- One group at the reader's position; returns its member count, or nil and the reason.
local function dissect_group(reader, tree, tvb, stream_offset, params, index, seen_keys)
  local start = reader.pos
  local key_bits = 3 * params.l_n
  if reader:left() < key_bits then return nil, "truncated in the key" end
  local key = reader:read(key_bits)
  local count, why = reader:read_gamma()
  if count == nil then return nil, why end
  local member_bits = params.l_z + 3 * params.l_p
  if reader:left() < count * member_bits then
    return nil, string.format("truncated in member %d", math.floor(reader:left() / member_bits))
  end
  local group_tree = tree:add(qlio, bit_range(tvb, stream_offset, start, reader.pos + count * member_bits),
                              string.format("Group %d: key 0x%X, %d members", index, key, count))
  local range = bit_range(tvb, stream_offset, start, reader.pos)
  group_tree:add(F.group_key, range, key)
  group_tree:add(F.group_members, range, count)
  if seen_keys[key] then
    group_tree:add_proto_expert_info(E.invalid, string.format("duplicate key 0x%X", key))
  end
  seen_keys[key] = true
  if qlio.prefs.show_members then
    add_members(reader, group_tree, tvb, stream_offset, params, count)
  else
    reader.pos = reader.pos + count * member_bits
  end
  return count, nil
end

local function dissect_quantized(tvb, tree, offset, params)
  if not have(tvb, tree, offset, 2, "MEASUREMENTS group count") then return nil end
  local groups = tvb(offset, 2):uint()
  tree:add(F.group_count, tvb(offset, 2))
  local stream_offset = offset + 2
  local reader = BitReader.new(tvb:raw(stream_offset, tvb:len() - stream_offset))
  local total, seen_keys = 0, {}
  for g = 0, groups - 1 do
    local count, why = dissect_group(reader, tree, tvb, stream_offset, params, g, seen_keys)
    if count == nil then
      tree:add_proto_expert_info(E.truncated, string.format("MEASUREMENTS: group %d %s", g, why))
      return nil
    end
    total = total + count
  end
  local stream_bits = reader.pos
  local padding = (8 - stream_bits % 8) % 8
  tree:add(F.stream_bits, stream_bits):set_generated()
  tree:add(F.padding_bits, padding):set_generated()
  tree:add(F.measurements, total):set_generated()
  if padding > 0 and reader:read(padding) ~= 0 then
    tree:add_proto_expert_info(E.invalid, "non-zero padding bits")
  end
  return stream_offset + (stream_bits + padding) / 8
end

local function dissect_floats(tvb, tree, offset)
  if not have(tvb, tree, offset, 4, "MEASUREMENTS count") then return nil end
  local count = tvb(offset, 4):uint()
  tree:add(F.float_count, tvb(offset, 4))
  offset = offset + 4
  if (tvb:len() - offset) ~= count * kFloatMeasurementBytes then
    tree:add_proto_expert_info(E.invalid, string.format("%d float measurements need %d bytes, %d present",
                               count, count * kFloatMeasurementBytes, tvb:len() - offset))
    return nil
  end
  local names = { F.p_x, F.p_y, F.p_z, F.n_x, F.n_y, F.n_z, F.residual }
  for i = 0, count - 1 do
    local at = offset + i * kFloatMeasurementBytes
    local sub = tree:add(qlio, tvb(at, kFloatMeasurementBytes), "Measurement " .. i)
    for j, field in ipairs(names) do sub:add(field, tvb(at + 4 * (j - 1), 4)) end
  end
  tree:add(F.measurements, count):set_generated()
  return offset + count * kFloatMeasurementBytes
end

local function dissect_measurements(tvb, pinfo, tree, offset)
  if not have(tvb, tree, offset, 8, "MEASUREMENTS t_k") then return nil end
  tree:add(F.t_k, tvb(offset, 8))
  local params, from_frame = params_for(pinfo.number)
  tree:add(F.meas_encoding, params.encoding):set_generated()
  if from_frame then tree:add(F.meas_params_frame, from_frame):set_generated() end
  if params.encoding == 1 then return dissect_floats(tvb, tree, offset + 8) end
  return dissect_quantized(tvb, tree, offset + 8, params)
end

local function dissect_scan_data(tvb, _, tree, offset)
  if not have(tvb, tree, offset, 21, "SCAN_DATA") then return nil end
  tree:add(F.scan_start, tvb(offset, 8))
  tree:add(F.scan_end, tvb(offset + 8, 8))
  tree:add(F.scan_codec, tvb(offset + 16, 1))
  tree:add(F.scan_length, tvb(offset + 17, 4))
  local length = tvb(offset + 17, 4):uint()
  if tvb:len() - offset - 21 < length then
    tree:add_proto_expert_info(E.truncated, "truncated in the SCAN_DATA payload")
    return nil
  end
  if length > 0 then tree:add(F.scan_payload, tvb(offset + 21, length)) end
  return offset + 21 + length
end

local bodies = {
  [1] = dissect_handshake,
  [2] = dissect_stamp_body(F.t_k, "POSE_REQUEST t_k"),
  [3] = dissect_pose_response,
  [4] = dissect_measurements,
  [5] = dissect_state_update,
  [6] = dissect_stamp_body(F.t, "HEARTBEAT t"),
  [7] = dissect_scan_data,
  [8] = dissect_end,
}

-- ---- QLIO message ----

function qlio.dissector(tvb, pinfo, tree)
  pinfo.cols.protocol = "QLIO"
  local root = tree:add(qlio, tvb())
  if not have(tvb, root, 0, kHeaderBytes, "the header") then return tvb:len() end
  local version, msg_type = tvb(0, 1):uint(), tvb(1, 1):uint()
  root:add(F.version, tvb(0, 1))
  root:add(F.type, tvb(1, 1))
  root:add(F.seq, tvb(2, 2))
  root:add(F.scan_id, tvb(4, 4))
  local name = message_types[msg_type] or string.format("type %d", msg_type)
  root:append_text(string.format(", %s, seq %d, scan %d", name, tvb(2, 2):uint(), tvb(4, 4):uint()))
  pinfo.cols.info:set(string.format("%s seq=%d scan=%d", name, tvb(2, 2):uint(), tvb(4, 4):uint()))
  if version ~= kProtocolVersion then
    root:add_proto_expert_info(E.invalid, string.format("unknown version %d", version))
    return tvb:len()
  end
  if bodies[msg_type] == nil then
    root:add_proto_expert_info(E.invalid, string.format("unknown message type %d", msg_type))
    return tvb:len()
  end
  local ending = bodies[msg_type](tvb, pinfo, root, kHeaderBytes)
  if ending ~= nil and ending < tvb:len() then
    root:add(F.trailing, tvb(ending))
    root:add_proto_expert_info(E.trailing, string.format("%d trailing bytes", tvb:len() - ending))
  end
  return tvb:len()
end

-- ---- UART framing: COBS and CRC-32C ----

local crc32c_table = {}
for i = 0, 255 do
  local crc = i
  for _ = 1, 8 do
    if bit32.band(crc, 1) == 1 then
      crc = bit32.bxor(bit32.rshift(crc, 1), 0x82F63B78)
    else
      crc = bit32.rshift(crc, 1)
    end
  end
  crc32c_table[i] = crc
end

local function crc32c(bytes, length)
  local crc = 0xFFFFFFFF
  for i = 1, length do
    local index = bit32.band(bit32.bxor(crc, bytes:byte(i)), 0xFF)
    crc = bit32.bxor(bit32.rshift(crc, 8), crc32c_table[index])
  end
  return bit32.bxor(crc, 0xFFFFFFFF)
end

-- Decodes COBS bytes (no delimiter). Returns the decoded string, or nil and the reason.
local function cobs_decode(encoded)
  local out, at, n = {}, 1, #encoded
  if n == 0 then return nil, "empty frame" end
  while at <= n do
    local code = encoded:byte(at)
    if code == 0 then return nil, string.format("0x00 inside the frame at byte %d", at - 1) end
    if at + code - 1 > n then
      return nil, string.format("code 0x%02X at byte %d points past the end", code, at - 1)
    end
    local block = encoded:sub(at + 1, at + code - 1)
    if block:find("\0", 1, true) then return nil, "0x00 inside the frame" end
    table.insert(out, block)
    at = at + code
    if code < 0xFF and at <= n then table.insert(out, "\0") end
  end
  return table.concat(out), nil
end

local function read_crc(decoded, length)
  local b = { decoded:byte(length + 1, length + kCrcBytes) }
  if kCrcLittleEndian then
    return ((b[4] * 256 + b[3]) * 256 + b[2]) * 256 + b[1]
  end
  return ((b[1] * 256 + b[2]) * 256 + b[3]) * 256 + b[4]
end

local function dissect_uart(tvb, pinfo, tree, offset, length)
  local wire = tvb(offset, length)
  tree:add(L.wire, wire)
  if length == 0 then
    tree:add_proto_expert_info(LE.bad_cobs, "empty frame")
    return
  end
  local encoded = wire:raw()
  if encoded:byte(length) == 0 then
    encoded = encoded:sub(1, length - 1)
  else
    tree:add_proto_expert_info(LE.no_delimiter)
  end
  local decoded, why = cobs_decode(encoded)
  if decoded == nil or #decoded < kCrcBytes then
    tree:add_proto_expert_info(LE.bad_cobs, why or "shorter than the CRC")
    return
  end
  local payload_length = #decoded - kCrcBytes
  local received, computed = read_crc(decoded, payload_length), crc32c(decoded, payload_length)
  tree:add(L.payload_length, payload_length):set_generated()
  tree:add(L.crc, received):set_generated()
  tree:add(L.crc_computed, computed):set_generated()
  tree:add(L.crc_valid, received == computed):set_generated()
  if received ~= computed then tree:add_proto_expert_info(LE.crc_mismatch) end
  local payload = ByteArray.new(decoded:sub(1, payload_length), true):tvb("UART payload")
  qlio.dissector(payload, pinfo, tree)
end

-- ---- SPI transfers ----

-- Reassembly per direction (0, 1) on the first pass, in capture order: the message a side's END
-- segment completes is kept under that packet and side, so later passes show it again.
local spi_rx = {}
local spi_messages = {}
local spi_dropped = {}

function qlio_link.init()
  spi_rx, spi_messages, spi_dropped = {}, {}, {}
end

local function u16le(raw, at) return raw:byte(at) + 256 * raw:byte(at + 1) end
local function u32le(raw, at)
  return ((raw:byte(at + 3) * 256 + raw:byte(at + 2)) * 256 + raw:byte(at + 1)) * 256 + raw:byte(at)
end

-- Checks one segment the way link/spi_framing.hpp's receiver does; returns nil or the reason.
local function spi_segment_error(raw, status, length, crc_ok)
  if bit32.band(status, kSpiReserved) ~= 0 then return "reserved status bits set" end
  if length > #raw - kSpiHeaderBytes then
    return string.format("length %d exceeds the transfer's %d payload bytes", length,
                         #raw - kSpiHeaderBytes)
  end
  if not crc_ok then return "CRC-32C mismatch" end
  return nil
end

-- First pass: feeds one valid segment of `direction` to its reassembly; returns true when it was
-- accepted (false: dropped, a sequence gap or a segment without its START).
local function spi_reassemble(key, direction, status, seq, payload)
  local rx = spi_rx[direction]
  local start = bit32.band(status, kSpiStart) ~= 0
  if start then
    rx = { parts = {}, next_seq = seq }
    spi_rx[direction] = rx
  end
  if rx == nil or rx.next_seq ~= seq then
    spi_rx[direction] = nil
    return false
  end
  table.insert(rx.parts, payload)
  rx.next_seq = (seq + 1) % 256
  if bit32.band(status, kSpiEnd) ~= 0 then
    spi_messages[key] = { bytes = table.concat(rx.parts), segments = #rx.parts }
    spi_rx[direction] = nil
  end
  return true
end

local function dissect_spi_side(tvb, pinfo, tree, offset, length, side, direction)
  local sub = tree:add(qlio_link, tvb(offset, length),
                       string.format("%s (%s)", side, directions[direction] or "?"))
  sub:add(L.spi_side, side):set_generated()
  sub:add(side == "MOSI" and L.mosi or L.miso, tvb(offset, length))
  if length < kSpiHeaderBytes then
    sub:add_proto_expert_info(LE.bad_segment, "shorter than the 8-byte segment header")
    return
  end
  local raw = tvb(offset, length):raw()
  local status = raw:byte(1)
  local status_item = sub:add(L.spi_status, tvb(offset, 1))
  status_item:add(L.spi_valid, tvb(offset, 1))
  status_item:add(L.spi_start, tvb(offset, 1))
  status_item:add(L.spi_end, tvb(offset, 1))
  status_item:add(L.spi_pending, tvb(offset, 1))
  if bit32.band(status, kSpiValid) == 0 then
    status_item:append_text(" (idle)")
    return
  end
  local seq, seg_length, crc = raw:byte(2), u16le(raw, 3), u32le(raw, 5)
  sub:add(L.spi_seq, tvb(offset + 1, 1))
  sub:add_le(L.spi_length, tvb(offset + 2, 2))
  sub:add_le(L.spi_crc, tvb(offset + 4, 4))
  local crc_ok = false
  if seg_length <= length - kSpiHeaderBytes then
    local covered = raw:sub(1, 4) .. raw:sub(kSpiHeaderBytes + 1, kSpiHeaderBytes + seg_length)
    crc_ok = crc32c(covered, #covered) == crc
    sub:add(L.spi_crc_valid, crc_ok):set_generated()
    if seg_length > 0 then sub:add(L.spi_segment, tvb(offset + kSpiHeaderBytes, seg_length)) end
  end
  local why = spi_segment_error(raw, status, seg_length, crc_ok)
  if why then
    sub:add_proto_expert_info(LE.bad_segment, why)
    if not pinfo.visited then spi_rx[direction] = nil end
    return
  end
  local key = pinfo.number .. ":" .. side
  if not pinfo.visited then
    local payload = raw:sub(kSpiHeaderBytes + 1, kSpiHeaderBytes + seg_length)
    if not spi_reassemble(key, direction, status, seq, payload) then spi_dropped[key] = true end
  end
  if spi_dropped[key] then
    sub:add_proto_expert_info(LE.segment_dropped, "sequence gap or no START: message discarded")
  end
  local message = spi_messages[key]
  if message then
    sub:add(L.spi_message_length, #message.bytes):set_generated()
    sub:add(L.spi_message_segments, message.segments):set_generated()
    local message_tvb = ByteArray.new(message.bytes, true):tvb("SPI message (" .. side .. ")")
    qlio.dissector(message_tvb, pinfo, tree)
  end
end

-- ---- Link pseudo-header ----

function qlio_link.dissector(tvb, pinfo, tree)
  pinfo.cols.protocol = "QLIO-LINK"
  local root = tree:add(qlio_link, tvb())
  if tvb:len() < kLinkHeaderBytes then
    root:add_proto_expert_info(LE.bad_header, "shorter than the 8-byte pseudo-header")
    return tvb:len()
  end
  local kind, direction, length = tvb(1, 1):uint(), tvb(2, 1):uint(), tvb(4, 4):uint()
  root:add(L.version, tvb(0, 1))
  root:add(L.kind, tvb(1, 1))
  root:add(L.direction, tvb(2, 1))
  local flags = root:add(L.flags, tvb(3, 1))
  flags:add(L.flag_crc_ok, tvb(3, 1))
  flags:add(L.flag_altered, tvb(3, 1))
  root:add(L.length, tvb(4, 4))
  local sides = kind == kLinkKindSpi and 2 or 1
  pinfo.cols.info:set(string.format("%s %s, %d bytes", link_kinds[kind] or "?",
                                    directions[direction] or "?", length))
  if tvb(0, 1):uint() ~= 1 or link_kinds[kind] == nil or
     tvb:len() - kLinkHeaderBytes ~= length * sides then
    root:add_proto_expert_info(LE.bad_header, "unknown version or kind, or length mismatch")
    return tvb:len()
  end
  if kind == kLinkKindUart then
    dissect_uart(tvb, pinfo, root, kLinkHeaderBytes, length)
  elseif length > 0 then
    -- MOSI travels the way the pseudo-header's direction says, MISO the other way.
    dissect_spi_side(tvb, pinfo, root, kLinkHeaderBytes, length, "MOSI", direction)
    dissect_spi_side(tvb, pinfo, root, kLinkHeaderBytes + length, length, "MISO", 1 - direction)
  end
  return tvb:len()
end

-- ---- Registration ----

DissectorTable.get("iso15765.subdissector"):add_for_decode_as(qlio)
local wtap_table = DissectorTable.get("wtap_encap")
wtap_table:add(wtap_encaps.USER0, qlio_link)
wtap_table:add(wtap_encaps.USER1, qlio_link)
