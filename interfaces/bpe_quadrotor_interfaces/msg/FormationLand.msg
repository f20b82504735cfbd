# Land-all request (/formation/land, latched): every vehicle lands. Sent by the leader or by the flight tool.

Auth auth

string reason
