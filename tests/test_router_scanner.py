"""`wl scanresults` parsing: both bands sorted by RSSI, last block kept, malformed blocks skipped."""

from __future__ import annotations

from wiros.csi.scanner import AccessPoint, parse_scanresults

OUTPUT = '''SSID: "office-ap-1"
Mode: Managed	RSSI: -47 dBm	SNR: 41 dB	noise: -88 dBm	Flags: RSSI on-channel 	Channel: 157/80
BSSID: 40:4E:36:5C:0F:62	Capability: ESS ShortSlot RRM

SSID: "lobby-2g"
Mode: Managed	RSSI: -70 dBm	SNR: 20 dB	noise: -90 dBm	Channel: 6
BSSID: 40:4e:36:00:00:01	Capability: ESS

SSID: "broken"
Mode: Managed	SNR: 20 dB	noise: -90 dBm	Channel: 11
BSSID: 40:4e:36:00:00:09	Capability: ESS

SSID: "lab-2g-40"
Mode: Managed	RSSI: -52 dBm	SNR: 30 dB	noise: -90 dBm	Channel: 1l
BSSID: 40:4e:36:00:00:02	Capability: ESS

SSID: ""
Mode: Managed	RSSI: -60 dBm	SNR: 30 dB	noise: -90 dBm	Channel: 36
BSSID: 40:4e:36:00:00:03	Capability: ESS

SSID: "real-wl-format"
Mode: Managed	RSSI: -30 dBm	SNR: 50 dB	noise: -90 dBm	Flags: RSSI on-channel 	Channel: 149
BSSID: 40:4e:36:00:00:04	Capability: ESS
Chanspec: 5GHz channel 155 80MHz (0xe09b)'''


def test_bands_split_and_both_sorted_last_kept():
    res = parse_scanresults(OUTPUT)
    assert [a.rssi_dbm for a in res.aps_5g] == [-30, -47, -60]
    assert [a.rssi_dbm for a in res.aps_2g] == [-52, -70]   # the 2.4 GHz list is sorted too (upstream bug)
    assert res.aps_5g[0] == AccessPoint("40:4e:36:00:00:04", 149, 80, -30, "real-wl-format")  # last block kept
    assert res.aps_5g[1] == AccessPoint("40:4e:36:5c:0f:62", 157, 80, -47, "office-ap-1")
    assert res.aps_2g[0].bw == 40 and res.aps_2g[1].bw == 20 and res.aps_5g[2].ssid == ""
    assert res.skipped == 1
    assert [a.rssi_dbm for a in res.all] == [-30, -47, -52, -60, -70]


def test_mac_filter_and_garbage():
    res = parse_scanresults(OUTPUT, "40:4e:36:00:*:*")
    assert {a.mac for a in res.all} == {"40:4e:36:00:00:0%d" % i for i in (1, 2, 3, 4)}
    assert parse_scanresults("").all == [] and parse_scanresults("\x00\xff garbage\nSSID:\n").all == []
